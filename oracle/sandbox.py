"""The learner's side of the reward worker: spawn it in a sandbox, trade state batches for rewards.

Isolation, strongest first, chosen by `SandboxLimits.isolation`:
- "namespaces" (needs root and util-linux `unshare`): fresh PID, mount and network namespaces (no
  network; its own /proc), the unprivileged user `nobody`, and every process it starts dies with the
  namespace when the worker ends or is killed, including ones that started a session of their own;
- "none": resource limits, a new session and a private temp dir only; the learner becomes a child
  subreaper so that orphans of the worker still reparent to it and are killed on close.
Both modes: limits on address space, CPU time, file size and processes, an environment with no
secrets, a private temp dir as working and home directory, and a wall-clock limit per step of a batch
(the learner sends one step's states, or a whole rollout's: see SandboxLimits).

The private temp dir is made in TMPDIR; for `nobody`, in the first of `WORKER_HOME_PLACES` it can reach
when it cannot reach TMPDIR (a TMPDIR of mode 0700, or under /root). Where it can reach none, the
candidate is not blamed: the evaluation fails as `internal`, saying what to change.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import json
import mmap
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
from pathlib import Path
from stat import S_IXGRP, S_IXOTH, S_IXUSR
from typing import Literal

import numpy as np
from pydantic import ValidationError

from oracle.errors import CandidateFailure
from oracle.limits import SandboxLimits
from oracle.messages import WorkerFailure, WorkerInit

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


WORKER_HOME_PLACES = ("/tmp", "/var/tmp", "/dev/shm")
"""Where the worker's private home is made when its unprivileged user cannot reach TMPDIR."""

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


def worker_home_place(uid: int | None, gid: int | None) -> str:
    """The folder the worker's private home is made in: TMPDIR, or for a worker that runs as `uid`
    (`nobody`), the first of `WORKER_HOME_PLACES` it may traverse when it may not traverse TMPDIR.
    Raises CandidateFailure (`internal`: the machine's, not the candidate's) where it may reach none."""
    tmpdir = tempfile.gettempdir()
    if uid is None:
        return tmpdir
    for place in dict.fromkeys([tmpdir, *WORKER_HOME_PLACES]):
        if _traversable(place, uid, gid):
            return place
    raise CandidateFailure(
        "internal",
        f"TMPDIR={tmpdir} is not reachable by the sandbox user nobody, nor is any of "
        f"{', '.join(WORKER_HOME_PLACES)}: point TMPDIR at a folder every user may traverse (mode o+x "
        "on it and on every folder above it)",
    )


def _traversable(folder: str, uid: int, gid: int | None) -> bool:
    # The worker drops every supplementary group: its uid and its one gid decide.
    path = Path(os.path.realpath(folder))
    if not path.is_dir():
        return False
    for part in (path, *path.parents):
        info = os.stat(part)
        if info.st_uid == uid:
            bit = S_IXUSR
        elif info.st_gid == gid:
            bit = S_IXGRP
        else:
            bit = S_IXOTH
        if not info.st_mode & bit:
            return False
    return True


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


def _cpu_seconds_below(pid: int) -> float:
    """User + system CPU of the live processes below `pid`, each with the children it reaped."""
    ticks, frontier = 0, _children_of(pid)
    while frontier:
        below = []
        for child in frontier:
            try:
                stat = Path(f"/proc/{child}/stat").read_text()
            except OSError:
                continue
            ticks += sum(int(f) for f in stat[stat.rindex(")") + 2 :].split()[11:15])  # utime..cstime
            below += _children_of(child)
        frontier = below
    return ticks / os.sysconf("SC_CLK_TCK")


MAX_TERMS = 32
"""The most terms a reward may report (reward_worker.py enforces it)."""
_ROW_REPLY_BYTES = (1 + MAX_TERMS) * 40
"""The worker's memory for one state's reply at most: each value a float object, a list slot and 8 bytes."""


class RewardWorker:
    """One candidate's sandboxed reward worker, owned by the learner that started it.

    `max_rows` is the largest batch the learner will send (states, whole steps of `n_envs`): the
    worker's address-space limit grows by that batch's buffers.
    """

    def __init__(
        self,
        code: str,
        filename: str,
        fields: list[tuple[str, tuple[int, ...]]],
        action_shape: tuple[int, ...],
        n_envs: int,
        limits: SandboxLimits,
        log_path: Path,
        max_rows: int | None = None,
    ):
        self.code, self.filename, self.limits, self.log_path = code, filename, limits, log_path
        self.fields, self.action_shape, self.n_envs = fields, action_shape, n_envs
        self.isolation = resolve_isolation(limits)
        self.term_names: list[str] = []
        self._row = sum(int(np.prod(s)) for _, s in fields) + int(np.prod(action_shape))
        self._batch_bytes = (max_rows or n_envs) * (2 * 8 * self._row + _ROW_REPLY_BYTES)
        self._proc: subprocess.Popen | None = None
        self._home: str | None = None
        self._known_children: set[int] = set()
        self._progress_map: mmap.mmap | None = None
        self.unreaped_cpu_seconds = 0.0
        """CPU time of the worker's processes that die unreaped by this process (read at `close`)."""

    # -- life cycle

    def start(self) -> None:
        """Spawn the worker and load the candidate; raises CandidateFailure if it does not load."""
        uid = gid = None
        if self.isolation == "namespaces":
            user = pwd.getpwnam("nobody")
            uid, gid = user.pw_uid, user.pw_gid
        self._home = tempfile.mkdtemp(prefix="arbo-reward-", dir=worker_home_place(uid, gid))
        if uid is not None:
            os.chown(self._home, uid, gid)
        else:
            _libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0)
            self._known_children = set(_children_of(os.getpid()))
        env = {**SAFE_ENV, "HOME": self._home, "TMPDIR": self._home}
        command = [sys.executable, "-I", "-X", "faulthandler", str(WORKER_SCRIPT)]
        if self.isolation == "namespaces":
            command = _unshare_prefix() + command
        # The worker counts the states of a batch it has done here, so a timeout can name the one that hung.
        progress_fd = os.memfd_create("arbo-reward-progress")
        os.ftruncate(progress_fd, 8)
        self._progress_map = mmap.mmap(progress_fd, 8)
        self._progress = memoryview(self._progress_map).cast("q")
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
                pass_fds=(progress_fd,),
                preexec_fn=functools.partial(self._limit, self.isolation == "namespaces"),
            )
        finally:
            log.close()
            os.close(progress_fd)
        init = WorkerInit(
            code=self.code,
            filename=self.filename,
            fields=[(name, int(np.prod(shape)), list(shape)) for name, shape in self.fields],
            action_shape=list(self.action_shape),
            progress_fd=progress_fd,
            uid=uid,
            gid=gid,
            workdir=self._home,
        )
        self._stdin, self._stdout = self._proc.stdin.fileno(), self._proc.stdout.fileno()
        self._poll = select.poll()
        self._poll.register(self._stdout, select.POLLIN)
        self._poll_out = select.poll()
        self._poll_out.register(self._stdin, select.POLLOUT)
        os.set_blocking(self._stdout, False)
        os.set_blocking(self._stdin, False)
        message = init.model_dump_json().encode()
        deadline = _Deadline(self.limits.load_seconds)
        self._write([struct.pack("<I", len(message)), message], deadline)
        self._read_frame(deadline, "loading the file")

    def _limit(self, privileged: bool) -> None:
        # Runs in the child between fork and exec.
        set_parent_death_signal()
        memory = self.limits.memory_mb * 1024 * 1024 + self._batch_bytes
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
            if self.isolation == "namespaces":
                # The interpreter below `unshare` dies with it, reaped by no one here: count it first.
                self.unreaped_cpu_seconds = _cpu_seconds_below(proc.pid)
            with contextlib.suppress(OSError):
                proc.stdin.close()
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            proc.stdout.close()
            if self.isolation == "none":
                self._kill_orphans()
        if self._progress_map is not None:
            self._progress.release()
            self._progress_map.close()
            self._progress_map = None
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

    # -- one batch of whole vectorised steps

    def compute(self, batch: np.ndarray) -> np.ndarray:
        """The (rows, 1 + terms) rewards of a (rows, row) float64 batch of whole steps (rows a multiple
        of n_envs, step-major): column 0 the total, then the terms in the order of `term_names`. Each
        step gets `call_seconds`; a failure on one state carries its row. Values are not checked for
        finiteness here."""
        batch = np.ascontiguousarray(batch, dtype=np.float64)
        rows = len(batch)
        if batch.ndim != 2 or batch.shape[1] != self._row or not rows or rows % self.n_envs:
            raise ValueError(f"batch shape {batch.shape}: need (k * {self.n_envs}, {self._row}), k >= 1")
        self._progress[0] = 0
        deadline = _Deadline(self.limits.call_seconds, rows // self.n_envs, self.n_envs, self._progress)
        self._write([struct.pack("<I", rows), batch], deadline)
        kind, payload = self._read_frame(deadline, "computing one step's rewards")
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
        if len(payload) - offset != 8 * rows * width:
            self.close()
            raise CandidateFailure("contract", "the reward worker sent a reply of the wrong size")
        return np.frombuffer(payload, dtype=np.float64, offset=offset).reshape(rows, width)

    # -- framing

    def _write(self, parts: list, deadline: _Deadline) -> None:
        # Non-blocking, so a worker that stops reading (a reward that broke its own loop) cannot hang us.
        views = [memoryview(p).cast("B") for p in parts]
        try:
            while views:
                try:
                    sent = os.writev(self._stdin, views)
                except BlockingIOError:
                    if not self._wait(self._poll_out, deadline):
                        raise self._timeout(deadline, "receiving a state batch") from None
                    continue
                while views and sent >= len(views[0]):
                    sent -= len(views[0])
                    views.pop(0)
                if views:
                    views[0] = views[0][sent:]
        except OSError:
            raise self._death("while receiving a state batch") from None

    def _wait(self, poll: select.poll, deadline: _Deadline) -> bool:
        """Wait for `poll`'s fd until the deadline; False when it passed first."""
        while True:
            left = deadline.left()
            if left <= 0:
                return False
            if poll.poll(left * 1000):
                return True

    def _read_frame(self, deadline: _Deadline, doing: str) -> tuple[int, memoryview]:
        data = self._read(5, deadline, doing, more=True)
        kind, length = struct.unpack_from("<BI", data)
        if len(data) < 5 + length:
            data += self._read(5 + length - len(data), deadline, doing)
        payload = memoryview(data)[5 : 5 + length]  # a view: the reply is not copied again
        if kind != 1:
            return kind, payload
        self.close()
        try:
            failure = WorkerFailure.model_validate_json(bytes(payload))
        except ValidationError as exc:
            message = "the reward worker sent a malformed failure report"
            raise CandidateFailure("contract", message, str(exc)) from None
        raise CandidateFailure(failure.kind, failure.message, failure.traceback, row=failure.row)

    def _read(self, n: int, deadline: _Deadline, doing: str, more: bool = False) -> bytes:
        # One frame normally arrives in one read: the worker writes it with one call. The pipe is
        # non-blocking, and the reply is usually there already when we look (the worker, woken by our
        # write, runs first on our CPU), so we poll only when a read finds nothing: one syscall less.
        chunks, got = [], 0
        while got < n:
            try:
                chunk = os.read(self._stdout, 1 << 16 if more else n - got)
            except BlockingIOError:
                if not self._wait(self._poll, deadline):
                    raise self._timeout(deadline, doing) from None
                continue
            if not chunk:
                raise self._death(doing)
            chunks.append(chunk)
            got += len(chunk)
        return chunks[0] if len(chunks) == 1 else b"".join(chunks)

    def _timeout(self, deadline: _Deadline, doing: str) -> CandidateFailure:
        row = deadline.row()
        self.close()
        if deadline.batch_overdue:
            return CandidateFailure(
                "timeout",
                f"the reward took longer than {deadline.total:g} s on {deadline.steps} steps' rewards "
                f"({deadline.seconds:g} s a step)",
                row=row,
            )
        return CandidateFailure(
            "timeout", f"the reward took longer than {deadline.seconds:g} s {doing}", row=row
        )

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


class _Deadline:
    """When the worker's reply is overdue. Loading: `seconds` after the start. A batch of `steps` steps:
    each step `seconds` from the moment the shared progress counter showed it started (looked at every
    quarter of `seconds`, so a step that hangs is caught within 1.25 x), and the batch as a whole
    `steps` x `seconds`, however the counter moves (the worker writes it, and might lie)."""

    def __init__(self, seconds: float, steps: int = 1, n_envs: int = 1, progress: memoryview | None = None):
        now = time.monotonic()
        self.seconds, self.steps, self.total = seconds, steps, seconds * steps
        self._n_envs, self._progress = n_envs, progress
        self._final = now + self.total
        self._step, self._step_due = 0, now + seconds
        self.batch_overdue = False
        """Set when the batch's own limit, not one step's, is what ran out."""

    def left(self) -> float:
        """Seconds to wait before looking again; 0 once overdue."""
        now = time.monotonic()
        if self._progress is not None:
            step = self.row() // self._n_envs
            if step > self._step:
                self._step, self._step_due = step, now + self.seconds
        due = min(self._final, self._step_due)
        if now >= due:
            self.batch_overdue = self.steps > 1 and self._final <= self._step_due
            return 0.0
        return due - now if self._progress is None or self.steps == 1 else min(due - now, self.seconds / 4)

    def row(self) -> int | None:
        """The state being computed, by the worker's own count (clamped to the batch)."""
        if self._progress is None:
            return None
        return min(max(int(self._progress[0]), 0), self.steps * self._n_envs - 1)
