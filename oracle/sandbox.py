"""The learner's side of the reward worker: spawn it in a sandbox, trade state batches for rewards.

Isolation, strongest first, chosen by `SandboxLimits.isolation`:
- "namespaces" (needs root and util-linux `unshare`): fresh PID, mount and network namespaces (no
  network; its own /proc), the unprivileged user `nobody`, and every process it starts dies with the
  namespace when the worker ends or is killed, including ones that started a session of their own;
- "none": resource limits, a new session and a private temp dir only; the learner becomes a child
  subreaper so that orphans of the worker still reparent to it and are killed on close.
Both modes: limits on address space, CPU time, file size and processes, an environment with no
secrets, a private temp dir as working and home directory, and a per-call wall-clock limit.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import json
import os
import pwd
import resource
import select
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from oracle.errors import CandidateFailure

WORKER_SCRIPT = Path(__file__).with_name("reward_worker.py")
PR_SET_PDEATHSIG = 1
PR_SET_CHILD_SUBREAPER = 36
SAFE_ENV = {
    "PATH": "/usr/local/bin:/usr/bin:/bin",
    "LANG": "C.UTF-8",
    "PYTHONHASHSEED": "0",
    "PYTHONDONTWRITEBYTECODE": "1",
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}


@dataclass(frozen=True)
class SandboxLimits:
    """Limits of one candidate's reward worker."""

    memory_mb: int = 1024
    """Address-space limit; a reward that needs more fails as `memory`."""
    cpu_seconds: int = 1800
    """CPU time for the worker's whole life (all calls of one training run)."""
    call_seconds: float = 10.0
    """Wall clock for one vectorised step's rewards; past it the worker is killed (`timeout`)."""
    load_seconds: float = 30.0
    """Wall clock for loading the file (imports and top-level code)."""
    file_mb: int = 32
    """Largest file the worker may write (its prints go to a log file)."""
    max_processes: int = 64
    """Processes the unprivileged user may hold (namespaces mode)."""
    isolation: Literal["auto", "namespaces", "none"] = "auto"
    """"auto" uses namespaces where the oracle has the privilege."""


_libc = ctypes.CDLL(None, use_errno=True)


def set_parent_death_signal() -> None:
    _libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


@functools.cache
def namespaces_available() -> bool:
    """Whether this process may sandbox the worker in namespaces as an unprivileged user."""
    if os.geteuid() != 0 or shutil.which("unshare") is None:
        return False
    try:
        pwd.getpwnam("nobody")
        probe = subprocess.run([*_unshare_prefix(), "true"], capture_output=True, timeout=10)
    except (KeyError, OSError, subprocess.TimeoutExpired):
        return False
    return probe.returncode == 0


def resolve_isolation(limits: SandboxLimits) -> Literal["namespaces", "none"]:
    if limits.isolation == "auto":
        return "namespaces" if namespaces_available() else "none"
    if limits.isolation == "namespaces" and not namespaces_available():
        raise RuntimeError("isolation='namespaces' needs root and util-linux unshare; use 'auto' or 'none'")
    return limits.isolation


def _unshare_prefix() -> list[str]:
    return ["unshare", "--pid", "--fork", "--kill-child", "--mount", "--mount-proc", "--net"]


def _children_of(pid: int) -> list[int]:
    children = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        # The command name may hold spaces and parentheses: the fields after the last ')' are fixed.
        fields = stat[stat.rindex(")") + 2 :].split()
        if int(fields[1]) == pid:
            children.append(int(entry))
    return children


class RewardWorker:
    """One candidate's sandboxed reward worker, owned by the learner that started it."""

    def __init__(
        self,
        code: str,
        filename: str,
        fields: list[tuple[str, tuple[int, ...]]],
        action_shape: tuple[int, ...],
        n_envs: int,
        limits: SandboxLimits,
        log_path: Path,
    ):
        self.code, self.filename, self.limits, self.log_path = code, filename, limits, log_path
        self.fields, self.action_shape, self.n_envs = fields, action_shape, n_envs
        self.isolation = resolve_isolation(limits)
        self.term_names: list[str] = []
        self._row = sum(int(np.prod(s)) for _, s in fields) + int(np.prod(action_shape))
        self._proc: subprocess.Popen | None = None
        self._home: str | None = None
        self._known_children: set[int] = set()

    # -- life cycle

    def start(self) -> None:
        """Spawn the worker and load the candidate; raises CandidateFailure if it does not load."""
        self._home = tempfile.mkdtemp(prefix="arbo-reward-")
        uid = gid = None
        if self.isolation == "namespaces":
            user = pwd.getpwnam("nobody")
            uid, gid = user.pw_uid, user.pw_gid
            os.chown(self._home, uid, gid)
        else:
            _libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0)
            self._known_children = set(_children_of(os.getpid()))
        env = {**SAFE_ENV, "HOME": self._home, "TMPDIR": self._home}
        command = [sys.executable, "-I", "-X", "faulthandler", str(WORKER_SCRIPT)]
        if self.isolation == "namespaces":
            command = _unshare_prefix() + command
        log = open(self.log_path, "ab")  # noqa: SIM115 - handed to the child, closed below
        try:
            self._proc = subprocess.Popen(
                command,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=log,
                bufsize=0,
                cwd=self._home,
                env=env,
                start_new_session=True,
                preexec_fn=functools.partial(self._limit, self.isolation == "namespaces"),
            )
        finally:
            log.close()
        init = {
            "code": self.code,
            "filename": self.filename,
            "fields": [[name, int(np.prod(shape)), list(shape)] for name, shape in self.fields],
            "action_shape": list(self.action_shape),
            "n_envs": self.n_envs,
            "uid": uid,
            "gid": gid,
            "workdir": self._home,
        }
        self._stdin, self._stdout = self._proc.stdin.fileno(), self._proc.stdout.fileno()
        self._poll = select.poll()
        self._poll.register(self._stdout, select.POLLIN)
        os.set_blocking(self._stdout, False)
        message = json.dumps(init).encode()
        self._write(struct.pack("<I", len(message)) + message)
        self._read_frame(self.limits.load_seconds, "loading the file")

    def _limit(self, privileged: bool) -> None:
        # Runs in the child between fork and exec.
        set_parent_death_signal()
        memory = self.limits.memory_mb * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_AS, (memory, memory))
        resource.setrlimit(resource.RLIMIT_CPU, (self.limits.cpu_seconds, self.limits.cpu_seconds + 5))
        size = self.limits.file_mb * 1024 * 1024
        resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))
        resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
        if privileged:
            resource.setrlimit(resource.RLIMIT_NPROC, (self.limits.max_processes, self.limits.max_processes))

    def close(self) -> None:
        """Kill the worker and everything it started; remove its temp dir."""
        proc, self._proc = self._proc, None
        if proc is not None:
            with contextlib.suppress(OSError):
                proc.stdin.close()
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            proc.stdout.close()
            if self.isolation == "none":
                self._kill_orphans()
        if self._home is not None:
            shutil.rmtree(self._home, ignore_errors=True)
            self._home = None

    def _kill_orphans(self) -> None:
        # Orphans of the worker reparent to us (the subreaper). Kill them until none is left: a reward
        # may fork faster than one pass.
        for _ in range(1000):
            orphans = [pid for pid in _children_of(os.getpid()) if pid not in self._known_children]
            if not orphans:
                return
            for pid in orphans:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(os.getpgid(pid), signal.SIGKILL)
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
                with contextlib.suppress(ChildProcessError):
                    os.waitpid(pid, 0)

    def __enter__(self) -> RewardWorker:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- one vectorised step

    def compute(self, batch: np.ndarray) -> np.ndarray:
        """The (n_envs, 1 + terms) rewards of a (n_envs, row) float64 batch: column 0 the total, then
        the terms in the order of `term_names`. Values are not checked for finiteness here."""
        batch = np.ascontiguousarray(batch, dtype=np.float64)
        if batch.shape != (self.n_envs, self._row):
            raise ValueError(f"batch shape {batch.shape} != {(self.n_envs, self._row)}")
        self._write(batch)
        kind, payload = self._read_frame(self.limits.call_seconds, "computing one step's rewards")
        offset = 0
        if kind == 0:
            (names_len,) = struct.unpack_from("<I", payload)
            try:
                self.term_names = json.loads(bytes(payload[4 : 4 + names_len]))
            except ValueError as exc:
                self.close()
                raise CandidateFailure(
                    "contract", f"the reward worker sent malformed term names ({exc})"
                ) from exc
            offset = 4 + names_len
        width = 1 + len(self.term_names)
        if len(payload) - offset != 8 * self.n_envs * width:
            self.close()
            raise CandidateFailure("contract", "the reward worker sent a reply of the wrong size")
        return np.frombuffer(payload, dtype=np.float64, offset=offset).reshape(self.n_envs, width)

    # -- framing

    def _write(self, data) -> None:
        view = memoryview(data).cast("B")
        try:
            while view:
                view = view[os.write(self._stdin, view) :]
        except OSError:
            raise self._death("while receiving a state batch") from None

    def _read_frame(self, seconds: float, doing: str) -> tuple[int, memoryview]:
        deadline = time.monotonic() + seconds
        data = self._read(5, deadline, doing, more=True)
        kind, length = struct.unpack_from("<BI", data)
        if len(data) < 5 + length:
            data += self._read(5 + length - len(data), deadline, doing)
        payload = memoryview(data)[5 : 5 + length]  # a view: the reply is not copied again
        if kind != 1:
            return kind, payload
        self.close()
        failure = json.loads(bytes(payload))
        raise CandidateFailure(failure["kind"], failure["message"], failure.get("traceback") or "")

    def _read(self, n: int, deadline: float, doing: str, more: bool = False) -> bytes:
        # One frame normally arrives in one read: the worker writes it with one call. The pipe is
        # non-blocking, and the reply is usually there already when we look (the worker, woken by our
        # write, runs first on our CPU), so we poll only when a read finds nothing: one syscall less.
        chunks, got = [], 0
        while got < n:
            try:
                chunk = os.read(self._stdout, 1 << 16 if more else n - got)
            except BlockingIOError:
                left = deadline - time.monotonic()
                if left <= 0 or not self._poll.poll(left * 1000):
                    self.close()
                    raise CandidateFailure(
                        "timeout", f"the reward took longer than {self._limit_for(doing):g} s {doing}"
                    ) from None
                continue
            if not chunk:
                raise self._death(doing)
            chunks.append(chunk)
            got += len(chunk)
        return chunks[0] if len(chunks) == 1 else b"".join(chunks)

    def _limit_for(self, doing: str) -> float:
        return self.limits.load_seconds if doing == "loading the file" else self.limits.call_seconds

    def _death(self, doing: str) -> CandidateFailure:
        proc = self._proc
        code = proc.wait() if proc is not None else None
        self.close()
        if code is not None and code > 128 and self.isolation == "namespaces":
            code = 128 - code  # the namespace's init reports a signal as 128 + its number
        if code is not None and code < 0:
            sig = signal.Signals(-code)
            if sig == signal.SIGXCPU:
                return CandidateFailure(
                    "timeout", f"the reward worker used up its {self.limits.cpu_seconds} s of CPU time"
                )
            if sig == signal.SIGXFSZ:
                return CandidateFailure(
                    "killed", f"the reward wrote more than {self.limits.file_mb} MB to a file"
                )
            return CandidateFailure("killed", f"the reward worker was killed by {sig.name} {doing}")
        return CandidateFailure("killed", f"the reward worker exited (status {code}) {doing}")
