"""A remote worker's side of one job: a private scratch dir, a CPU of its own, `evaluate`, the files back.

Shared by every worker process of one machine, under the scratch root (`$ARBO_SCRATCH`, default
`<tmp>/arbo-scratch`):

    cpu-slots/cpu<k>.lock   held (flock) by the job training on CPU k: Ray counts CPUs but pins nothing;
                            a job waiting for the host's gate (a halving rung) lets go of it meanwhile
    job-<id>.lock           held by the job that owns job-<id>/ for as long as it runs
    job-<id>/               its TMPDIR: the learner's workdir and checkpoints, the reward worker's home,
                            SB3's and torch's leftovers, the Rerun segments before they go back

A force-cancelled or killed job never runs its `finally`, but the kernel drops its locks: every job
starts by removing the scratch dirs whose lock is free, and so does `clean_scratch` after a cancel.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import os
import shutil
import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

from oracle.evaluation import evaluate
from oracle.executors.jobs import Answer, CandidateOutcome, Segment
from oracle.gates import Decision, ScoringPoint
from oracle.job import CandidateJob
from oracle.stopping import Verdict

SCRATCH_ENV = "ARBO_SCRATCH"


def scratch_root() -> Path:
    root = Path(os.environ.get(SCRATCH_ENV) or Path(tempfile.gettempdir()) / "arbo-scratch")
    (root / "cpu-slots").mkdir(parents=True, exist_ok=True)
    # Traversable by the sandbox's unprivileged user, whose home lies inside; listable by root alone.
    root.chmod(0o711)
    return root


def clean_scratch(root: Path, wait: float = 10.0) -> int:
    """Remove the scratch dirs of jobs that are gone (their lock is free); how many were removed.

    A job just killed may hold its lock, and its learner write files, for a moment more (Ray kills
    them within ~2 s): for up to `wait` seconds its lock is waited for and its dir removed again."""
    deadline = time.monotonic() + wait
    removed = 0
    for lock_path in sorted(root.glob("job-*.lock")):
        with open(lock_path, "a") as lock:
            if not _lock_by(lock, deadline):
                continue  # a live job's
            folder = lock_path.with_suffix("")
            shutil.rmtree(folder, ignore_errors=True)
            while folder.exists() and time.monotonic() < deadline:
                time.sleep(0.2)
                shutil.rmtree(folder, ignore_errors=True)
            lock_path.unlink(missing_ok=True)
            removed += 1
    return removed


def _lock_by(lock, deadline: float) -> bool:
    while True:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.2)


@contextlib.contextmanager
def private_dir(root: Path) -> Iterator[Path]:
    """A job's own scratch dir, locked while it lives, gone when it ends."""
    name = f"job-{uuid.uuid4().hex[:16]}"
    lock_path = root / f"{name}.lock"
    with open(lock_path, "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # before the dir exists: a cleaner never sees it unlocked
        folder = root / name
        folder.mkdir(mode=0o711)
        try:
            yield folder
        finally:
            shutil.rmtree(folder, ignore_errors=True)
            lock_path.unlink(missing_ok=True)


class CpuSlot:
    """A CPU no other job of this machine trains on, held (a lock file) from `take` to `give_back`;
    the kernel drops the lock of a job that dies."""

    def __init__(self, root: Path):
        self.slots = root / "cpu-slots"
        self.cpu: int | None = None
        self._lock = None

    def take(self) -> int:
        allowed = sorted(os.sched_getaffinity(0))
        while True:
            for cpu in allowed:
                lock = open(self.slots / f"cpu{cpu}.lock", "a")  # noqa: SIM115 (held until given back)
                try:
                    fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    lock.close()
                    continue
                self.cpu, self._lock = cpu, lock
                return cpu
            # More jobs than CPUs on this machine (a node started with more --num-cpus than it has, or
            # candidates past a halving rung while others wait at it).
            time.sleep(0.5)

    def give_back(self) -> None:
        if self._lock is not None:
            self._lock.close()
            self.cpu, self._lock = None, None


@contextlib.contextmanager
def cpu_slot(root: Path) -> Iterator[int]:
    """A CPU no other job of this machine trains on, held until the job ends (or dies)."""
    slot = CpuSlot(root)
    try:
        yield slot.take()
    finally:
        slot.give_back()


Ask = Callable[[ScoringPoint], Answer]
"""Puts a scoring point to the host's gate and blocks until it answers (the Ray driver's board)."""


@dataclasses.dataclass
class _RemoteGate:
    """A job's gate on a worker: the host decides; the CPU is given back while waiting for it."""

    ask: Ask
    slot: CpuSlot

    def decide(self, point: ScoringPoint) -> Decision:
        self.slot.give_back()
        try:
            answer = self.ask(point)
        finally:
            cpu = self.slot.take()
        verdict = Verdict(stop=answer.stop, reason=answer.reason)
        return Decision(verdict, answer.rule, cpu=None if answer.stop else cpu)


@contextlib.contextmanager
def _tempdir(folder: Path) -> Iterator[None]:
    # evaluate's mkdtemp and every child (learner, SB3, torch, the reward worker's home) land in `folder`.
    saved_env, saved = os.environ.get("TMPDIR"), tempfile.tempdir
    os.environ["TMPDIR"] = tempfile.tempdir = str(folder)
    try:
        yield
    finally:
        tempfile.tempdir = saved
        if saved_env is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = saved_env


def run_job(
    job: CandidateJob,
    executor: str,
    progress: Callable[[str, int, int], None] | None = None,
    ask: Ask | None = None,
) -> CandidateOutcome:
    """Train and score `job` on this machine; return the result and the files the host keeps. With
    `ask`, each scoring point is put to the host's gate through it (a stopping rule is on)."""
    root = scratch_root()
    clean_scratch(root, wait=0.0)
    slot = CpuSlot(root)
    cpu = slot.take()
    gate = _RemoteGate(ask, slot) if ask is not None else None
    try:
        return _run_here(job.model_copy(update={"cpu": cpu}), executor, progress, gate, root)
    finally:
        slot.give_back()


def _run_here(job: CandidateJob, executor: str, progress, gate, root: Path) -> CandidateOutcome:
    with private_dir(root) as scratch:
        tmp = scratch / "tmp"
        tmp.mkdir(mode=0o711)
        segments = scratch / "segments"
        recording = (
            dataclasses.replace(job.recording, segment_dir=str(segments), live_url=None)
            if job.recording is not None
            else None
        )
        policy = scratch / "policy.pt" if job.keep_policy else None
        # The same job with this machine's paths: its segment dir, its policy file.
        here = {"recording": recording, "keep_policy": str(policy) if policy else None}
        with _tempdir(tmp):
            result = evaluate(job.model_copy(update=here), progress=progress, gate=gate)
        return CandidateOutcome(
            result=result.model_copy(update={"executor": executor}),
            segments=[Segment(name=p.name, data=p.read_bytes()) for p in sorted(segments.glob("*.rrd"))],
            policy=policy.read_bytes() if policy is not None and policy.exists() else None,
        )
