"""A run's validation: its incumbent retrained on seeds no search used, as the runner makes it and the
report and `experiment status` read it.

The record is `<run>/host/validation.json`, an `arbo_mcp.host.validate.ValidationResult` that `arbo
validate` writes signed with the run's key (`arbo_mcp.host.signed_record`, purpose `validation`, named
by the run id). In an experiment whose spec sets `validate_seeds`, the runner makes it once the run has
finished: a child `arbo validate RUN --seeds S --workers K --json` holding the run's lock (so no host of
the run can be alive beside it) on K CPU slots, or on the Ray cluster with `--executor ray`. A
validation stopped half-way resumes seed by seed: `arbo validate` keeps each seed's result in the run's
signed result cache, so asked again it trains only the seeds it had not finished.

The stage of a run (`stage`): `waiting` for the run to finish, `pending` (to be made), `running`,
`validated` (a record for the run's incumbent as it stands, on exactly the spec's seeds), `outdated`
(a record for another incumbent or other seeds: made again), `no_incumbent` (nothing scored: nothing
to validate), `untrusted` (the record does not verify: the runner refuses to overwrite it, so that
whoever looks finds what was there), `failed` (the child failed; the runner's note says how).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from arbo_mcp.experiments.launch import Job
from arbo_mcp.experiments.layout import ExperimentLayout
from arbo_mcp.host.errors import HostError, UntrustedRecordError
from arbo_mcp.host.key import load_key
from arbo_mcp.host.runconfig import RunConfig, read_run_toml
from arbo_mcp.host.signed_record import VALIDATION, read_signed
from arbo_mcp.host.spending import Spent
from arbo_mcp.host.validate import ValidationResult, validation_path
from arbo_mcp.workspace import CandidateRecord, ChainBrokenError, RunLayout, read_observations

WAITING, PENDING, RUNNING, VALIDATED, OUTDATED, NO_INCUMBENT, UNTRUSTED, FAILED = (
    "waiting",
    "pending",
    "running",
    "validated",
    "outdated",
    "no_incumbent",
    "untrusted",
    "failed",
)
TO_MAKE = (PENDING, OUTDATED)
"""The stages in which the runner starts a validation."""


@dataclass
class ValidationStage:
    """Where one run's validation stands: a column of `experiment status` and an object of its --json."""

    state: str
    seeds: list[int]
    """The seeds the spec asks for."""
    mean: float | None = None
    """The validated score (mean over the seeds that scored), once `validated`."""
    scored: int = 0
    note: str = ""

    def shown(self) -> str:
        if self.state == VALIDATED:
            if self.mean is None:
                return f"no seed scored (0/{len(self.seeds)})"
            return f"{self.mean:.4f} ({self.scored}/{len(self.seeds)} seeds)"
        return self.state.replace("_", " ")


def read_validation(layout: RunLayout, config: RunConfig) -> ValidationResult | None:
    """The run's validation if it has one; raises `UntrustedRecordError` if it does not verify."""
    path = validation_path(layout)
    if not path.exists():
        return None
    try:
        return read_signed(path, load_key(layout.key), VALIDATION, config.run_id, ValidationResult)
    except UntrustedRecordError as error:
        raise UntrustedRecordError(
            f"{error}; validate the run again (`arbo validate {layout.root}`), or remove {path}"
        ) from None


def unusable(validation: ValidationResult, config: RunConfig, best: CandidateRecord | None) -> str | None:
    """Why this validation cannot stand for the run's incumbent, or None if it can (the report's rule)."""
    incumbent = validation.incumbent
    if best is None or (incumbent.code_sha, incumbent.search_score) != (best.code_sha, best.score):
        now = "no incumbent" if best is None else f"{best.file} ({best.score:.3f})"
        return (
            f"it retrained {incumbent.file} ({incumbent.search_score:.3f}) but the incumbent is now {now}: "
            "the run went on after it was validated; validate it again"
        )
    if config.seed in {s.seed for s in validation.seeds}:
        return (
            f"its seeds include the run's search seed {config.seed}, whose score selection picked; "
            "validate it on other seeds"
        )
    if validation.mean is None:
        return "every validation seed failed: " + ", ".join(str(s) for s in validation.failed)
    return None


def incumbent_of(candidates: list[CandidateRecord]) -> CandidateRecord | None:
    """The highest-scoring fully trained candidate, the earliest of equals: what `arbo validate` retrains
    (a candidate a stopping rule ended early is never the incumbent)."""
    best = None
    for candidate in candidates:
        if candidate.fully_trained and (best is None or candidate.score > best.score):
            best = candidate
    return best


def stage(root: Path, seeds: tuple[int, ...]) -> ValidationStage:
    """Where the validation of the run at `root` stands, from its files alone (see the module's states)."""
    asked = list(seeds)
    layout = RunLayout(root)
    if not layout.run_toml.exists():
        return ValidationStage(WAITING, asked)
    try:
        config = read_run_toml(layout.run_toml)
        observations = read_observations(layout.observations)
    except (HostError, ChainBrokenError) as exc:
        return ValidationStage(FAILED, asked, note=str(exc))
    if not observations or not Spent.of(observations).finished(config):
        return ValidationStage(WAITING, asked)
    best = incumbent_of([c for o in observations for c in o.raw.candidates])
    if best is None:
        return ValidationStage(NO_INCUMBENT, asked, note="no candidate scored: there is nothing to validate")
    try:
        record = read_validation(layout, config)
    except (HostError, UntrustedRecordError) as exc:
        return ValidationStage(UNTRUSTED, asked, note=str(exc))
    if record is None:
        return ValidationStage(PENDING, asked)
    if (record.incumbent.code_sha, record.incumbent.search_score) != (best.code_sha, best.score):
        note = f"the record retrained {record.incumbent.file}, the incumbent is now {best.file}"
        return ValidationStage(OUTDATED, asked, note=note)
    if sorted(s.seed for s in record.seeds) != sorted(asked):
        note = f"the record has seeds {', '.join(str(s.seed) for s in record.seeds)}"
        return ValidationStage(OUTDATED, asked, note=note)
    return ValidationStage(VALIDATED, asked, mean=record.mean, scored=record.scored)


def job(layout: ExperimentLayout, key: str, seeds: tuple[int, ...], workers: int) -> Job:
    """The child that validates run `key` (`<arm>/<task>-s<seed>`) on `workers` CPUs, under the run's lock."""
    name = key.replace("/", "--")
    return Job(
        key=f"validation {key}",
        argv=[
            "validate",
            str(layout.run_root(key)),
            "--seeds",
            ",".join(map(str, seeds)),
            "--workers",
            str(workers),
            "--json",
        ],
        log=layout.logs / f"validate--{name}.log",
        lock=layout.run_lock(key),
        cpus=len(seeds),
        trains=True,
    )
