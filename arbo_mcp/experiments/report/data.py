"""What a report reads: the runs (their host observation logs), grouped into arms, and the reference points.

Nothing here reads a workspace, an agent's notes or a mirror: a run is its frozen run.toml, its
authoritative `host/observations.jsonl`, each line checked against the run's signed journal
(`arbo_mcp.host.provenance`, the rule `--resume` applies), and its signed validation record if it has
one; a reference point is a result signed with the experiment's key (`arbo_mcp.experiments.signing`).
Whatever does not verify stops the report with a sentence naming it, so every number of the report is
one the trusted side wrote.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import tasks
from arbo_mcp.experiments import reference_points as bl
from arbo_mcp.experiments.errors import ReportError
from arbo_mcp.experiments.layout import ExperimentLayout, is_experiment, is_run
from arbo_mcp.experiments.signing import read_reference_point
from arbo_mcp.experiments.validation import incumbent_of, read_validation, unusable
from arbo_mcp.host.errors import HostKeyError, RunTomlError, UntrustedRecordError
from arbo_mcp.host.provenance import verified_observations
from arbo_mcp.host.runconfig import RunConfig, read_run_toml
from arbo_mcp.host.spending import Spent
from arbo_mcp.host.validate import ValidationResult
from arbo_mcp.workspace import CandidateRecord, ChainBrokenError, Observation, RunLayout

SECOND_POINTS = bl.SECOND
"""The second reference point, the first of these measured: the sparse reward, a traffic network's
fixed-time programme, the power grid's do-nothing operator, the untrained policy (the order in which
the runner picks the one it measures, so an experiment kept with an older runner's untrained policy for
the grid reads that until its do-nothing point is measured)."""
POINTS = (bl.REFERENCE, *SECOND_POINTS)
LABELS = {
    bl.REFERENCE: "reference reward",
    bl.SPARSE: "sparse reward",
    bl.FIXED_TIME: "fixed-time programme",
    bl.DO_NOTHING: "do-nothing operator",
    bl.UNTRAINED: "untrained policy",
}
"""How the report names each reference point."""
Headline = Literal["validated", "final best"]


@dataclass
class Run:
    """One search: its configuration and its observation lines."""

    root: Path
    arm: str
    config: RunConfig
    observations: list[Observation]
    validation: ValidationResult | None = None
    """The run's validation record, where it has one that scores its incumbent (see `validation_note`)."""
    validation_note: str | None = None
    """Why the run's validation record is not used, if it has one that is not."""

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
    def spent(self) -> Spent:
        """What the run spent: samples, attempts, training, CPU (host/spending.py)."""
        return Spent.of(self.observations)

    @property
    def finished(self) -> bool:
        return self.spent.finished(self.config)

    def candidates(self) -> list[CandidateRecord]:
        """Every attempted candidate in sample order (round, then file), failed ones included."""
        return [c for o in self.observations for c in o.raw.candidates]

    def best(self) -> CandidateRecord | None:
        """The highest-scoring candidate (the first of equals): the incumbent the search returns."""
        return incumbent_of(self.candidates())

    def final_best(self) -> float | None:
        best = self.best()
        return None if best is None else best.score

    def validated(self) -> float | None:
        """The incumbent's mean score over the validation seeds, where a usable validation exists."""
        return None if self.validation is None else self.validation.mean

    def headline(self, kind: Headline) -> float | None:
        return self.validated() if kind == "validated" else self.final_best()

    def best_after_rounds(self) -> list[tuple[int, float | None]]:
        """(samples used, best score so far) after each round: the host's own counts; the best of the
        fully trained candidates (a stopped one's partial score is never what a search returns)."""
        points, best = [], None
        for o in self.observations:
            for c in o.raw.candidates:
                if c.fully_trained and (best is None or c.score > best):
                    best = c.score
            points.append((o.samples_used, best))
        return points

    def best_after_training(self) -> list[tuple[int, float | None]]:
        """(training spent, best score so far) after each round: the training its candidates spent so far
        (the sum of their `trained`, in the task's budget unit) against the best of the fully trained."""
        spent, points = 0, []
        for o, (_, best) in zip(self.observations, self.best_after_rounds(), strict=True):
            spent += sum(c.trained for c in o.raw.candidates)
            points.append((spent, best))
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
    points: dict[bl.Baseline, CandidateRecord] = field(default_factory=dict)
    """Every reference point's verified result (`read_points` fills it)."""

    @property
    def tasks(self) -> list[str]:
        return sorted({r.task for a in self.arms for r in a.runs})

    def read_points(self) -> None:
        """Read and verify every kept reference point of the runs; a file that does not verify stops here."""
        self.points.clear()
        for arm in self.arms:
            for run in arm.runs:
                for which in POINTS:
                    point = bl.Baseline(run.task, run.config.profile, which, run.seed)
                    try:
                        record = read_reference_point(self.baselines, point)
                    except UntrustedRecordError as error:
                        raise ReportError(
                            f"the reference point {point.key} is not reported: {error}"
                        ) from None
                    if record is not None:
                        self.points[point] = record

    def baseline(self, run: Run, which: str) -> CandidateRecord | None:
        return self.points.get(bl.Baseline(run.task, run.config.profile, which, run.seed))

    def headline(self, task: str) -> Headline:
        """`validated` where every run of the task that scored has a usable validation, else `final best`."""
        scored = [r for a in self.arms for r in a.on(task) if r.final_best() is not None]
        return "validated" if scored and all(r.validated() is not None for r in scored) else "final best"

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
        """The second reference point's name and mean: the first of `SECOND_POINTS` that was measured."""
        for which in SECOND_POINTS:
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
        arms = _group([_config(RunLayout(p)) for p in paths], paths)
        target = out or Path("report")
        store = ExperimentLayout(target)
        full = full_method
    if not arms:
        raise ReportError(f"no run in {', '.join(map(str, paths))} has a run.toml yet: nothing to report")
    names = [a.name for a in arms]
    if full is not None and full not in names:
        raise ReportError(f"--full-method {full!r} is not an arm; the arms are {', '.join(names)}")
    inputs = Inputs(arms, full or names[0], store, paths)
    inputs.read_points()
    return inputs, target


def _read(root: Path, arm: str) -> Run:
    layout = RunLayout(root)
    config = _config(layout)
    try:
        observations = verified_observations(layout)
        validation = read_validation(layout, config)
    except (HostKeyError, UntrustedRecordError, ChainBrokenError) as exc:
        raise ReportError(
            f"{root}: its records do not verify, so it is not reported: {str(exc).rstrip('.')}. To report "
            "the other runs, move this run directory out of the way (or leave it out of the paths given)."
        ) from None
    run = Run(root, arm, config, observations)
    if validation is not None:
        note = unusable(validation, config, run.best())
        if note is None:
            run.validation = validation
        else:
            run.validation_note = f"{layout.host / 'validation.json'} is not used: {note}"
    return run


def _config(layout: RunLayout) -> RunConfig:
    try:
        return read_run_toml(layout.run_toml)
    except RunTomlError as exc:  # its sentence says how to restore it
        raise ReportError(f"{exc} Or move the run out of the way to report the others.") from None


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
