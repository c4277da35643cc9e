"""Results by normalised code: a repeat is not retrained, and only results the cache's owner wrote count.

Each entry is signed: its first line is an HMAC-SHA256, under the owner's key, of the entry's name and
its result's bytes. An entry that does not verify (written by anyone else, changed, renamed, or
hard-linked in) is ignored, named in `rejected`, and its code is trained again. The run's host passes
its own key (the one it signs its journal with); a cache used outside a run keeps a key of its own in
`<root>/.key`.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
import threading
from collections.abc import Container
from pathlib import Path

from pydantic import ValidationError

from arbo_mcp.shared.atomic import write_atomic
from oracle.errors import CACHEABLE_FAILURES
from oracle.results import CandidateResult

KEY_FILE = ".key"


class ResultCache:
    """One signed JSON file per (task, profile, seed, code hash) under `root`.

    `only`, when given, is the code hashes whose entries may be used at all: the host passes the codes
    an earlier round of the run scored, so any other hit is trained again.
    """

    def __init__(self, root: Path, key: bytes | None = None, only: Container[str] | None = None):
        self.root = Path(root)
        self._key = key
        self.only = only
        self._key_lock = threading.Lock()
        self.rejected: list[str] = []
        """Names of entries that did not verify and were ignored, in the order they were met."""

    def _path(self, task: str, profile: str, seed: int, sha: str) -> Path:
        return self.root / f"{task}.{profile}.seed{seed}.{sha}.json"

    def get(self, task: str, profile: str, seed: int, sha: str) -> CandidateResult | None:
        if self.only is not None and sha not in self.only:
            return None
        path = self._path(task, profile, seed, sha)
        try:
            fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
        except FileNotFoundError:
            return None
        except OSError:  # a symbolic link, or unreadable
            self.rejected.append(path.name)
            return None
        with os.fdopen(fd, "rb") as f:
            info = os.fstat(f.fileno())
            data = f.read() if stat.S_ISREG(info.st_mode) and info.st_nlink == 1 else b""
        mac, _, payload = data.partition(b"\n")
        if not payload or not hmac.compare_digest(
            self._sign(path.name, payload), mac.decode("ascii", "replace")
        ):
            self.rejected.append(path.name)
            return None
        try:
            result = CandidateResult.model_validate_json(payload)
        except ValidationError:
            self.rejected.append(path.name)
            return None
        if (result.task, result.profile, result.seed, result.code_sha) != (task, profile, seed, sha):
            self.rejected.append(path.name)
            return None
        return result

    def put(self, result: CandidateResult) -> bool:
        """Store `result` unless its failure may not repeat (timeouts, kills, oracle faults) or a stopping
        rule ended it (where depends on the other candidates, not on the code alone)."""
        if result.duplicate or result.stopped_at is not None:
            return False
        if result.error is not None and result.error.kind not in CACHEABLE_FAILURES:
            return False
        self.root.mkdir(parents=True, exist_ok=True)
        path = self._path(result.task, result.profile, result.seed, result.code_sha)
        payload = result.model_dump_json().encode()
        write_atomic(path, self._sign(path.name, payload).encode() + b"\n" + payload, mode=0o600)
        return True

    def _sign(self, name: str, payload: bytes) -> str:
        mac = hmac.new(self._owner_key(), digestmod=hashlib.sha256)
        for part in (name.encode(), payload):
            mac.update(len(part).to_bytes(8, "big"))
            mac.update(part)
        return mac.hexdigest()

    def _owner_key(self) -> bytes:
        with self._key_lock:  # a round's candidates look up from threads of their own
            if self._key is None:
                self._key = _own_key(self.root / KEY_FILE)
            return self._key


def _own_key(path: Path) -> bytes:
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o400)
    except FileExistsError:
        return bytes.fromhex(path.read_text().strip())
    key = secrets.token_bytes(32)
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    return key
