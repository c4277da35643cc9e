"""A run's validation record, as the report reads it: the incumbent retrained on seeds no search used.

The record is `<run>/host/validation.json`, an `arbo_mcp.host.validate.ValidationResult` signed with the
run's key (`arbo_mcp.host.signed_record`, purpose `validation`, named by the run id). One that does not
verify stops the report, naming the run. One that verifies but does not score the run's incumbent as
it stands is not used, and the report says why: the run went on after it was validated (another
incumbent), a validation seed is the run's own search seed (its score is the one selection picked), or
no seed scored.
"""

from __future__ import annotations

from arbo_mcp.host.errors import UntrustedRecordError
from arbo_mcp.host.key import load_key
from arbo_mcp.host.runconfig import RunConfig
from arbo_mcp.host.signed_record import VALIDATION, read_signed
from arbo_mcp.host.validate import ValidationResult, validation_path
from arbo_mcp.workspace import CandidateRecord, RunLayout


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
    """Why this validation cannot stand for the run's incumbent, or None if it can."""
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
