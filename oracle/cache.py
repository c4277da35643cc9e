"""Results by normalised code: a repeat is not retrained."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from oracle.errors import CACHEABLE_FAILURES
from oracle.results import CandidateResult


class ResultCache:
    """One JSON file per (task, profile, seed, code hash) under `root`."""

    def __init__(self, root: Path):
        self.root = Path(root)

    def _path(self, task: str, profile: str, seed: int, sha: str) -> Path:
        return self.root / f"{task}.{profile}.seed{seed}.{sha}.json"

    def get(self, task: str, profile: str, seed: int, sha: str) -> CandidateResult | None:
        path = self._path(task, profile, seed, sha)
        if not path.exists():
            return None
        return CandidateResult.model_validate_json(path.read_text())

    def put(self, result: CandidateResult) -> bool:
        """Store `result` unless its failure may not repeat (timeouts, kills, oracle faults)."""
        if result.duplicate or (result.error is not None and result.error.kind not in CACHEABLE_FAILURES):
            return False
        self.root.mkdir(parents=True, exist_ok=True)
        path = self._path(result.task, result.profile, result.seed, result.code_sha)
        fd, tmp = tempfile.mkstemp(dir=self.root, prefix=".tmp-")
        with os.fdopen(fd, "w") as f:
            f.write(result.model_dump_json())
        os.replace(tmp, path)
        return True
