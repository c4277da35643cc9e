"""The oracle's own child processes (learner, scorer): their environment and their event pipe.

A child is `python -m <module>` with one job (JSON) on its stdin and one event (JSON) per line on its
stdout, parsed with the child's event type (oracle/messages.py); its stderr goes to a log file.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import BaseModel, TypeAdapter, ValidationError

TRUSTED_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "PYTHONHASHSEED": "0",
}
_PROJECT_ROOT = str(Path(__file__).resolve().parent.parent)


def child_env() -> dict[str, str]:
    """This process's environment with one thread per numeric library and the project importable."""
    env = {**os.environ, **TRUSTED_ENV}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (_PROJECT_ROOT, env.get("PYTHONPATH")) if p)
    return env


class MalformedEvent(Exception):
    """A child wrote a line that is not one of its events (oracle/messages.py): the two sides disagree."""


def run_child(
    module: str, job: BaseModel, events: TypeAdapter, log_path: Path, on_event: Callable[[Any], None]
) -> int:
    """Run `python -m module` on `job`, handing each event line, parsed as `events`, to `on_event`;
    returns its exit status."""
    with log_path.open("ab") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", module],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=log,
            env=child_env(),
            text=True,
        )
        try:
            proc.stdin.write(job.model_dump_json())
            proc.stdin.close()
            for line in proc.stdout:
                try:
                    event = events.validate_json(line)
                except ValidationError as exc:
                    raise MalformedEvent(f"{module} wrote a malformed event: {exc}") from None
                on_event(event)
        except BaseException:
            proc.kill()
            raise
        finally:
            proc.stdout.close()
            status = proc.wait()
        return status


def tail(path: Path, lines: int = 30) -> str:
    """The last lines of a child's log, or nothing if it cannot be read."""
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""
