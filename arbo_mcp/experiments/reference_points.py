"""The reference points of a report: the task's own shipped rewards, trained like any candidate.

`reference` is the task's reference reward (the environment's hand-written one), measured by `arbo
evaluate`, and beside it the task's second reference point, the first the task has of: its sparse
reward (`sparse`, by `arbo evaluate`); a traffic network's fixed-time signal programmes (`fixed_time`)
or the power grid's do-nothing operator (`do_nothing`), each played by `python -m
arbo_mcp.experiments.controllers`; the policy PPO starts from (`untrained`, `python -m
oracle.untrained`) for a task whose metric scores saved policies. Each is measured at the profile and
seed of the runs it is drawn beside, and kept as `baselines/<task>/<profile>/<which>-s<seed>.json`, so
a later run of the experiment, or a report, never measures it again.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pydantic import ValidationError

import tasks
from arbo_mcp.experiments.controllers import DO_NOTHING, FIXED_TIME
from arbo_mcp.experiments.launch import Job
from arbo_mcp.experiments.layout import ExperimentLayout
from arbo_mcp.experiments.signing import read_reference_point, write_reference_point
from arbo_mcp.workspace import CandidateRecord

REFERENCE, SPARSE, UNTRAINED = "reference", "sparse", "untrained"
SECOND = (SPARSE, FIXED_TIME, DO_NOTHING, UNTRAINED)
"""The second reference point, the first of these a task has (benchmarks/suite_row.py's order)."""
UNTRAINED_MODULE, CONTROLLERS_MODULE = "oracle.untrained", "arbo_mcp.experiments.controllers"
MEASURED_BY = {UNTRAINED: UNTRAINED_MODULE, FIXED_TIME: CONTROLLERS_MODULE, DO_NOTHING: CONTROLLERS_MODULE}
"""The points that train nothing, each with the module that measures it (the others: `arbo evaluate`)."""


def shipped_rewards(task_id: str) -> dict[str, Path | None]:
    """The task's baselines by name: the reference reward's file, and the second point's (None for a
    point that trains nothing: it has no file; no second point for a task that has none of them)."""
    task = tasks.make(task_id)
    found: dict[str, Path | None] = {REFERENCE: tasks.reference_reward_file(task)}
    sparse = tasks.sparse_reward_file(task)
    if sparse is not None:
        found[SPARSE] = sparse
    elif hasattr(task, "fixed_time_training_episodes"):
        found[FIXED_TIME] = None
    elif hasattr(task, "do_nothing_score"):
        found[DO_NOTHING] = None
    elif task.spec.metric.scored_on == "checkpoints":
        found[UNTRAINED] = None
    return found


@dataclass(frozen=True)
class Baseline:
    """One shipped reward on one task, profile and seed."""

    task: str
    profile: str
    which: str
    seed: int

    @property
    def key(self) -> str:
        return f"{self.which} {self.task}-s{self.seed} ({self.profile})"

    def job(self, layout: ExperimentLayout, file: Path | None) -> Job:
        result = layout.baseline(self.task, self.profile, self.which, self.seed)
        name = f"baseline--{self.task}--{self.profile}--{self.which}-s{self.seed}"
        where = ["--task", self.task, "--profile", self.profile, "--seed", str(self.seed)]
        if self.which == UNTRAINED:
            module, argv = UNTRAINED_MODULE, where
        elif self.which in MEASURED_BY:
            module, argv = MEASURED_BY[self.which], [self.which, *where]
        else:
            module, argv = "arbo_mcp.cli", ["evaluate", str(file), *where, "--json", "--no-rerun"]
        return Job(
            key=self.key,
            argv=argv,
            log=layout.logs / f"{name}.log",
            lock=layout.locks / f"{name}.lock",
            stdout=result.with_name(f".{result.name}.part"),
            module=module,
            trains=self.which not in MEASURED_BY,
        )


def needed(layout: ExperimentLayout, runs: list[tuple[str, str, int]]) -> list[tuple[Baseline, Path | None]]:
    """The baselines of these (task, profile, seed) runs that have no result yet, with their files."""
    todo = []
    for task, profile, seed in sorted(set(runs)):
        for which, file in shipped_rewards(task).items():
            baseline = Baseline(task, profile, which, seed)
            if read(layout, baseline) is None:
                todo.append((baseline, file))
    return todo


def read(layout: ExperimentLayout, baseline: Baseline) -> CandidateRecord | None:
    """The kept result, or None if it was never measured."""
    return read_reference_point(layout, baseline)


def keep(layout: ExperimentLayout, baseline: Baseline, job: Job) -> CandidateRecord:
    """Check what `arbo evaluate --json` printed and keep it as the baseline's result."""
    assert job.stdout is not None
    raw = job.stdout.read_bytes()
    try:
        record = CandidateRecord.model_validate_json(raw.strip().splitlines()[-1] if raw.strip() else b"")
    except ValidationError as exc:
        raise ValueError(
            f"`arbo evaluate` printed no result for {baseline.key}: {exc}; see {job.log}"
        ) from None
    write_reference_point(layout, baseline, record)
    job.stdout.unlink()
    return record
