"""A record kept in a file of its own and signed, for readers that must tell the trusted side's work
from a forgery: a run's validation (`host/validation.json`, the run's key) and an experiment's
reference-point results (`baselines/…`, the experiment's key).

The file is one line: the record's JSON with a `mac` field appended, as a journal line is
(`arbo_mcp.host.journal`). The mac is HMAC-SHA256 (`arbo_mcp.host.key.sign`) under the key, over the
record's purpose (`validation`, `reference-point`), its name (the run id; the reference point's key)
and the record's JSON bytes. Purpose and name bind a record to its place: a validation cannot pass for
a reference point, nor seed 1's result for seed 0's. Reading checks the signature before it parses
anything, and a missing file is None: the record was not made yet.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import TypeVar

from pydantic import BaseModel, ValidationError

from arbo_mcp.host.errors import UntrustedRecordError
from arbo_mcp.host.key import sign, verify
from arbo_mcp.shared.atomic import write_atomic

VALIDATION = "validation"
"""The purpose of a run's `host/validation.json` (named by the run id, signed with the run's key)."""
REFERENCE_POINT = "reference-point"
"""The purpose of an experiment's reference-point result (named by the point's key, the experiment's key)."""

M = TypeVar("M", bound=BaseModel)
_MAC = re.compile(rb',"mac":"([0-9a-f]{64})"\}\n?$')
MAX_BYTES = 64 << 20
"""A record larger than this is not one the trusted side wrote (a validation is a few kB)."""


def signed_line(key: bytes, purpose: str, name: str, record: BaseModel) -> bytes:
    """The file's bytes for `record`: its JSON with the mac appended, and a newline."""
    body = record.model_dump_json().encode()
    mac = sign(key, purpose.encode(), name.encode(), body)
    return body[:-1] + b',"mac":"' + mac.encode() + b'"}\n'


def write_signed(path: Path, key: bytes, purpose: str, name: str, record: BaseModel) -> None:
    """Write `record` to `path` atomically, signed."""
    write_atomic(Path(path), signed_line(key, purpose, name, record))


def read_signed(path: Path, key: bytes, purpose: str, name: str, model: type[M]) -> M | None:
    """The record at `path` if its signature verifies; None if there is no file.

    Raises `UntrustedRecordError` with a sentence naming the file when it cannot be read, carries no
    signature, does not verify, or verifies but does not hold a `model`.
    """
    path = Path(path)
    try:
        if path.stat().st_size > MAX_BYTES:
            raise UntrustedRecordError(
                f"{path} is larger than {MAX_BYTES >> 20} MiB: it is not a {purpose} record"
            )
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as error:
        raise UntrustedRecordError(f"{path} cannot be read ({error.strerror or error})") from None
    found = _MAC.search(data)
    if found is None:
        raise UntrustedRecordError(
            f"{path} carries no signature: it was not written by the trusted side, or was written before "
            f"{purpose} records were signed"
        )
    body = data[: found.start()] + b"}"
    if not verify(key, found[1].decode(), purpose.encode(), name.encode(), body):
        raise UntrustedRecordError(
            f"{path} does not verify under its key: it was changed after it was written, or it is the "
            f"{purpose} record of something else"
        )
    try:
        return model.model_validate_json(body)
    except ValidationError as error:
        raise UntrustedRecordError(f"{path} is signed but is not a {purpose} record: {error}") from None
