"""The experiment's key, and the reference-point results it signs.

A reference point (the task's reference reward, its sparse reward, the untrained policy, ...) is
measured once per task, profile and seed and kept under `baselines/` of the experiment (of the report
folder, for run directories), where every arm's comparison reads it. Each result is kept as a signed
record (`arbo_mcp.host.signed_record`) under the experiment's own key, `<experiment>/key` (made on the
first write, 0400), named by the point's key (`reference reacher-s0 (quick)`): a result that was
edited, moved to another seed, or written by anything but the trusted side does not verify, and the
report refuses it, naming the file.

Writers: the runner and `arbo report` keep a measured result with `write_reference_point` (the one
call that replaces the unsigned write). Readers: `read_reference_point`, which raises
`UntrustedRecordError` for a file that does not verify and returns None for one never measured.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from arbo_mcp.host.errors import HostKeyError, UntrustedRecordError
from arbo_mcp.host.key import create_key, load_key
from arbo_mcp.host.signed_record import REFERENCE_POINT, read_signed, write_signed
from arbo_mcp.workspace import CandidateRecord

if TYPE_CHECKING:
    from arbo_mcp.experiments.layout import ExperimentLayout
    from arbo_mcp.experiments.reference_points import Baseline


def key_path(layout: ExperimentLayout) -> Path:
    return layout.root / "key"


def experiment_key(layout: ExperimentLayout) -> bytes:
    """The experiment's key, made now if it has none (two processes racing to make it get the same)."""
    path = key_path(layout)
    if not path.exists():
        layout.root.mkdir(parents=True, exist_ok=True)
        try:
            return create_key(path)
        except FileExistsError:
            pass
    return load_key(path)


def write_reference_point(layout: ExperimentLayout, point: Baseline, record: CandidateRecord) -> Path:
    """Keep `record` as the point's result, signed with the experiment's key; return its path."""
    path = layout.baseline(point.task, point.profile, point.which, point.seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_signed(path, experiment_key(layout), REFERENCE_POINT, point.key, record)
    return path


def read_reference_point(layout: ExperimentLayout, point: Baseline) -> CandidateRecord | None:
    """The point's kept result if its signature verifies; None if it was never measured.

    Raises `UntrustedRecordError` with a sentence that names the file and what to do.
    """
    path = layout.baseline(point.task, point.profile, point.which, point.seed)
    if not os.path.lexists(path):
        return None
    fix = f"delete {path} and run `arbo report` again to measure it afresh"
    if not key_path(layout).exists():
        raise UntrustedRecordError(
            f"{path} cannot be checked: the experiment's key {key_path(layout)} is missing (the result was "
            f"kept before reference points were signed, or the key was removed); {fix}"
        )
    try:
        key = load_key(key_path(layout))
    except HostKeyError:
        raise UntrustedRecordError(
            f"{path} cannot be checked: {key_path(layout)} does not hold the experiment's key; {fix}"
        ) from None
    try:
        return read_signed(path, key, REFERENCE_POINT, point.key, CandidateRecord)
    except UntrustedRecordError as error:
        raise UntrustedRecordError(f"{error}; {fix}") from None
