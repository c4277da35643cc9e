"""Starting the experiment's child processes: the one place that knows how a job becomes a process.

A job is one `arbo` command line (a search, `arbo run`, or a baseline, `arbo evaluate`). The local
launcher starts it as a child on the CPUs it is given, so that the oracle's own pinning of candidates
stays within them. The Ray launcher starts the same child here, unpinned, and points its oracle at a
Ray cluster (`--executor ray`): each run's host, agent and MCP server stay on this machine, its
candidates train on the cluster's nodes, and the CPUs the runner shares out are the cluster's.
Either way the child's life is tied to the runner's and to a lock:

- the child leads a session of its own, so a terminal's Ctrl-C reaches the runner alone, which stops
  each child once, as Ctrl-C stops `arbo run` (and each host is scheduled as a session of its own);
- the child gets PR_SET_PDEATHSIG(SIGKILL): if the runner dies, even by SIGKILL, its hosts die with it
  (each host's resume kills the agent an interrupted round left behind, from its journal);
- the child inherits the job's lock (an flock on a file of the experiment), and holds it as long as
  it lives; a runner that starts later cannot take the lock while an older host of the same run is
  still alive, so two hosts never drive one run directory at once, whatever killed what.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from arbo_mcp.experiments.errors import ClusterError
from arbo_mcp.host.executor_options import ExecutorOptions

if TYPE_CHECKING:
    from oracle.executors import ClusterSize

PR_SET_PDEATHSIG = 1
_libc = ctypes.CDLL(None, use_errno=True)


@dataclass(frozen=True)
class Job:
    """One child `arbo` process the runner wants."""

    key: str
    """What the progress display and the errors call it, e.g. `minimax/reacher-s0`."""
    argv: list[str]
    """Arguments of `module`, e.g. ["run", "--resume", DIR]."""
    log: Path
    """The child's stderr (and stdout, unless `stdout` is given)."""
    lock: Path
    cpus: int = 1
    """CPUs the job needs (a search trains up to N_max candidates at once, one per CPU)."""
    stdout: Path | None = None
    module: str = "arbo_mcp.cli"
    """The Python module the child runs (`python -m`): `arbo` itself, or `oracle.untrained`."""
    trains: bool = False
    """The child trains candidates through the oracle's executor (`arbo run`, `arbo evaluate`), so it
    takes `--executor`; False for a child that trains nothing (`oracle.untrained`)."""


def try_lock(path: Path) -> int | None:
    """An open fd holding an exclusive flock on `path`, or None if another process holds it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    return fd


def lock_is_held(path: Path) -> bool:
    """True while some process holds the lock (probes it without keeping it)."""
    if not path.exists():
        return False
    fd = try_lock(path)
    if fd is None:
        return True
    os.close(fd)
    return False


def lock_owner(path: Path) -> str:
    """The pid the lock file names (written by whoever took it), for messages."""
    with contextlib.suppress(OSError):
        return path.read_text().strip() or "unknown"
    return "unknown"


class Started:
    """A running job: its process, the CPUs it holds and its lock."""

    def __init__(self, job: Job, proc: subprocess.Popen, cpus: list[int], lock_fd: int):
        self.job = job
        self.proc = proc
        self.cpus = cpus
        self._lock_fd: int | None = lock_fd

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self) -> int | None:
        code = self.proc.poll()
        if code is not None:
            self.release()
        return code

    def interrupt(self) -> None:
        """Ask the child to stop as Ctrl-C would (the host kills its agent and exits)."""
        with contextlib.suppress(ProcessLookupError):
            self.proc.send_signal(signal.SIGINT)

    def kill(self) -> None:
        with contextlib.suppress(ProcessLookupError):
            self.proc.kill()

    def release(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None


class LocalLauncher:
    """Starts each job as a child process of this one, on the given CPUs: candidates train here."""

    def cpus(self) -> int:
        """How many CPUs the runner shares out among its jobs: those this process may use."""
        return len(os.sched_getaffinity(0))

    def where(self, cpus: int) -> str:
        """Where the jobs train, for the progress display."""
        return f"{cpus} CPUs"

    def start(self, job: Job, cpus: list[int], lock_fd: int) -> Started:
        """Start `job` on `cpus`; the child inherits `lock_fd` (the job's lock, taken with `try_lock`)."""
        return _spawn(job, job.argv, cpus, lock_fd)


class RayLauncher(LocalLauncher):
    """Starts each job here, its candidates training on a Ray cluster: the CPUs shared out are the
    cluster's, asked of it once (through a driver child: this package never imports ray)."""

    def __init__(self, executor: ExecutorOptions):
        from oracle.executors import cluster_address

        self.executor = executor
        self.address = cluster_address(executor.ray_address)
        self._size: ClusterSize | None = None

    def size(self) -> ClusterSize:
        """The cluster's nodes and CPUs; raises ClusterError, saying what to do, if it cannot be used."""
        if self._size is None:
            from oracle.errors import ExecutorUnavailable
            from oracle.executors import cluster_size

            try:
                self._size = cluster_size(self.address)
            except ExecutorUnavailable as exc:
                raise ClusterError(
                    f"{exc}. No run was started: start the cluster (docs/cluster.md), or fix --ray-address "
                    "or RAY_ADDRESS, and run the same command again"
                ) from None
        return self._size

    def cpus(self) -> int:
        return self.size().cpus

    def where(self, cpus: int) -> str:
        size = self.size()
        nodes = "1 node" if size.nodes == 1 else f"{size.nodes} nodes"
        return f"{cpus} CPUs of the Ray cluster at {size.address}, {nodes}"

    def start(self, job: Job, cpus: list[int], lock_fd: int) -> Started:
        """Start `job` here; a job that trains gets `--executor ray` and is not pinned (its host and agent
        use this machine as a whole; what is shared out are the cluster's CPUs, which Ray places)."""
        if not job.trains:
            return _spawn(job, job.argv, cpus, lock_fd)
        return _spawn(job, [*job.argv, *self.executor.argv()], None, lock_fd)


def _spawn(job: Job, args: list[str], cpus: list[int] | None, lock_fd: int) -> Started:
    fd = lock_fd
    job.log.parent.mkdir(parents=True, exist_ok=True)
    argv = [sys.executable, "-m", job.module, *args]
    try:
        with contextlib.ExitStack() as files:
            log = files.enter_context(open(job.log, "ab"))
            out = files.enter_context(open(job.stdout, "wb")) if job.stdout else log
            proc = subprocess.Popen(
                argv,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=log,
                pass_fds=(fd,),
                start_new_session=True,
                preexec_fn=_tie_to(os.getpid(), cpus),
            )
    except BaseException:
        os.close(fd)
        raise
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{proc.pid}\n".encode(), 0)
    return Started(job, proc, cpus or [], fd)


def _tie_to(parent: int, cpus: list[int] | None):
    def setup() -> None:  # runs in the child between fork and exec
        _libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != parent:  # the runner died before the prctl took effect
            os._exit(1)
        # A runner started with `&` or nohup ignores SIGINT and its children would inherit that; the
        # runner stops a run with SIGINT (`Started.interrupt`), so the run must hear it.
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        if cpus is not None:
            os.sched_setaffinity(0, cpus)

    return setup
