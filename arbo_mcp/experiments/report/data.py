"""What a report reads: the runs (their host observation logs), grouped into arms, and the baselines.

Nothing here reads a workspace, an agent's notes or a mirror: a run is its frozen run.toml and its
authoritative `host/observations.jsonl`, read through the workspace package's reader (which checks the
hash chain), so every number of the report is one the host wrote.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import tasks
from arbo_mcp.experiments import reference_points as bl
from arbo_mcp.experiments.errors import ReportError
from arbo_mcp.experiments.layout import ExperimentLayout, is_experiment, is_run
from arbo_mcp.host.runconfig import RunConfig, read_run_toml
from arbo_mcp.workspace import CandidateRecord, ChainBrokenError, Observation, RunLayout, read_observations


@dataclass
class Run:
    """One search: its configuration and its observation lines."""

    root: Path
    arm: str
    config: RunConfig
    observations: list[Observation]

    @property
    def task(self) -> str:
        return self.config.task

    @property
    def seed(self) -> int:
        return self.config.seed

    @property
    def samples(self) -> int:
        return self.observations[-1].samples_used if self.observations else 0

    @property
    def attempts(self) -> int:
        return self.observations[-1].attempts_used if self.observations else 0

    @property
    def finished(self) -> bool:
        return self.samples >= self.config.budget or self.attempts >= self.config.max_attempts

    def candidates(self) -> list[CandidateRecord]:
        """Every attempted candidate in sample order (round, then file), failed ones included."""
        return [c for o in self.observations for c in o.raw.candidates]

    def best(self) -> CandidateRecord | None:
        """The highest-scoring candidate (the first of equals): the incumbent the search returns."""
        best = None
        for candidate in self.candidates():
            if candidate.ok and (best is None or candidate.score > best.score):
                best = candidate
        return best

    def final_best(self) -> float | None:
        best = self.best()
        return None if best is None else best.score

    def best_after_rounds(self) -> list[tuple[int, float | None]]:
        """(samples used, best score so far) after each round: the host's own counts."""
        points, best = [], None
        for o in self.observations:
            for c in o.raw.candidates:
                if c.ok and (best is None or c.score > best):
                    best = c.score
            points.append((o.samples_used, best))
        return points

    def best_at(self, samples: int) -> float:
        """The best score of the rounds whose samples were all spent by `samples`; NaN before any."""
        found = math.nan
        for used, best in self.best_after_rounds():
            if used > samples:
                break
            found = math.nan if best is None else best
        return found


@dataclass
class Arm:
    """Runs of one configuration over seeds (and tasks)."""

    name: str
    runs: list[Run] = field(default_factory=list)

    def on(self, task: str) -> list[Run]:
        return sorted((r for r in self.runs if r.task == task), key=lambda r: r.seed)


@dataclass
class Inputs:
    """Everything a report is computed from."""

    arms: list[Arm]
    full_method: str
    baselines: ExperimentLayout
    """Where the baselines' results are kept (the experiment, or the report folder for run dirs)."""
    sources: list[Path]

    @property
    def tasks(self) -> list[str]:
        return sorted({r.task for a in self.arms for r in a.runs})

    def baseline(self, run: Run, which: str) -> CandidateRecord | None:
        return bl.read(self.baselines, bl.Baseline(run.task, run.config.profile, which, run.seed))

    def baseline_scores(self, task: str, which: str) -> list[tuple[int, CandidateRecord]]:
        """(seed, result) of one baseline at every (profile, seed) the task's runs used."""
        seen = {}
        for arm in self.arms:
            for run in arm.on(task):
                record = self.baseline(run, which)
                if record is not None:
                    seen[(run.config.profile, run.seed)] = record
        return [(seed, record) for (_, seed), record in sorted(seen.items())]

    def baseline_mean(self, task: str, which: str) -> float | None:
        scores = [r.score for _, r in self.baseline_scores(task, which) if r.ok]
        return sum(scores) / len(scores) if scores else None

    def second(self, task: str) -> tuple[str, float | None]:
        """The second reference point's name and mean: the sparse reward, else the untrained policy."""
        for which in bl.SECOND:
            value = self.baseline_mean(task, which)
            if value is not None:
                return which, value
        return bl.SPARSE, None


def load(paths: list[Path], full_method: str | None = None, out: Path | None = None) -> tuple[Inputs, Path]:
    """The runs of the experiment directory, or of the run directories, in `paths`; and the report folder."""
    paths = [Path(p) for p in paths]
    experiments = [p for p in paths if is_experiment(p)]
    if len(experiments) == 1 and len(paths) == 1:
        layout = ExperimentLayout(experiments[0])
        order, spec_full = _spec_arms(layout.spec)
        runs = [_read(layout.run_root(key), key.split("/")[0]) for key in layout.run_keys()]
        names = order + sorted({r.arm for r in runs} - set(order))
        arms = [Arm(n, [r for r in runs if r.arm == n]) for n in names]
        arms = [a for a in arms if a.runs]
        target = out or layout.report
        store = layout
        full = full_method or spec_full
    else:
        for p in paths:
            if not is_run(p):
                what = (
                    "an experiment directory, which is reported on its own" if is_experiment(p) else "a run"
                )
                raise ReportError(
                    f"{p} is not a run directory (no run.toml){'' if not is_experiment(p) else ': it is ' + what}; "
                    "give one experiment directory, or one or more run directories"
                )
        arms = _group([read_run_toml(RunLayout(p).run_toml) for p in paths], paths)
        target = out or Path("report")
        store = ExperimentLayout(target)
        full = full_method
    if not arms:
        raise ReportError(f"no run in {', '.join(map(str, paths))} has a run.toml yet: nothing to report")
    names = [a.name for a in arms]
    if full is not None and full not in names:
        raise ReportError(f"--full-method {full!r} is not an arm; the arms are {', '.join(names)}")
    return Inputs(arms, full or names[0], store, paths), target


def _read(root: Path, arm: str) -> Run:
    layout = RunLayout(root)
    try:
        observations = read_observations(layout.observations)
    except ChainBrokenError as exc:
        raise ReportError(
            f"{root}: its observation log does not verify, so it is not reported: {exc}"
        ) from None
    return Run(root, arm, read_run_toml(layout.run_toml), observations)


def _spec_arms(spec: Path) -> tuple[list[str], str | None]:
    # The spec as it was run, for its arm order and full_method only: its options are each run's run.toml.
    try:
        data = tomllib.loads(spec.read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return [], None
    arms = list(data.get("arms", {}))
    return arms, data.get("full_method", arms[0] if arms else None)


def _group(configs: list[RunConfig], paths: list[Path]) -> list[Arm]:
    """Run directories of one configuration (all but run id, seed and creation time) form one arm."""
    arms: dict[str, Arm] = {}
    by_config: dict[str, str] = {}
    for config, path in zip(configs, paths, strict=True):
        shape = config.model_dump_json(exclude={"run_id", "seed", "created"})
        if shape not in by_config:
            label = config.agent if not config.model else f"{config.agent}:{config.model}"
            name, n = label, 2
            while name in arms:
                name, n = f"{label}#{n}", n + 1
            by_config[shape] = name
            arms[name] = Arm(name)
        arms[by_config[shape]].runs.append(_read(path, by_config[shape]))
    return list(arms.values())


def task_spec(task: str) -> tasks.TaskSpec:
    return tasks.make(task).spec
