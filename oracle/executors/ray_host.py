"""The Ray executor's host side: a driver child process per batch, and the host's files kept here.

The driver (`python -m oracle.executors.ray_driver`, the one module that imports ray) connects to the
cluster, submits the jobs and reports back one JSON line per event. It lives in a child process
because Ray ends its driver when the head has been gone for ~60 s: the host sees the pipe close,
reports the round as interrupted (`on_interrupt`), keeps every outcome that already came back, and
starts a new driver for the rest until the cluster answers again (or `reconnect_timeout` passes:
then `ExecutorUnavailable`, and `arbo run --resume` continues the round, with another address if need
be). Ctrl-C makes the driver cancel every remote candidate with `force=True` and clean the workers'
scratch dirs before the host goes: the host closes the driver's stdin, which a host that dies closes
too (Ray's own SIGTERM handler, installed by `ray.init`, would end the driver before it cleans).

Here on the host: each outcome's Rerun segments are written into the run's segment dir (and sent to
the live viewer, which a remote worker cannot reach), the kept policy is written where it was asked,
and the workers' progress reaches the host's progress callback. With a gate (a stopping rule), each
scoring point a remote job reports is decided here by the host's gate, on a thread of its own (a
halving rung waits for the batch's other candidates), and answered on the driver's stdin.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import os
import subprocess
import sys
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

from pydantic import TypeAdapter

from arbo_mcp.shared.atomic import write_atomic
from oracle.children import child_env
from oracle.errors import ExecutorUnavailable
from oracle.executors.jobs import (
    Answer,
    CandidateJob,
    CandidateOutcome,
    DriverMessage,
    DriverRequest,
    Failed,
    Scored,
)
from oracle.gates import Gate, ScoringPoint
from oracle.job import Progress, profile_label
from oracle.normalise import code_sha
from oracle.recording import live_stream, read_chunks
from oracle.results import CandidateError, CandidateResult

DRIVER_MODULE = "oracle.executors.ray_driver"
CANCEL_SECONDS = 90.0
"""How long a cancelled driver may take to stop the remote candidates and clean their scratch dirs."""
SIZE_SECONDS = 60.0
"""How long `cluster_size` waits for the cluster to answer: Ray refuses a wrong token in about 20 s,
but retries an address where nothing listens without end."""

RAY_MISSING = (
    "the ray executor needs Ray on this machine and on every node: pip install 'arbo-mcp[ray]' "
    "(see docs/cluster.md)"
)

_messages: TypeAdapter[DriverMessage] = TypeAdapter(DriverMessage)


def cluster_address(address: str | None = None) -> str:
    """The cluster a driver connects to: `address`, else $RAY_ADDRESS, else the one started here (`auto`)."""
    return address or os.environ.get("RAY_ADDRESS") or "auto"


@dataclasses.dataclass(frozen=True)
class ClusterSize:
    """What a Ray cluster has right now: its live nodes and the CPUs they offer candidates."""

    address: str
    nodes: int
    cpus: int


def cluster_size(address: str | None = None, timeout: float = SIZE_SECONDS) -> ClusterSize:
    """Ask the cluster at `address` (see `cluster_address`) for its nodes and CPUs, through a driver child
    (this process never imports ray). Raises ExecutorUnavailable, with Ray's reason, if it cannot be
    reached, refuses the token, or has no CPUs."""
    if importlib.util.find_spec("ray") is None:
        raise ExecutorUnavailable(RAY_MISSING)
    address = cluster_address(address)
    proc = subprocess.Popen(
        [sys.executable, "-m", DRIVER_MODULE],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=child_env(),
        text=True,
        start_new_session=True,
    )
    try:
        out, err = proc.communicate(DriverRequest(address=address, jobs={}).model_dump_json() + "\n", timeout)
    except BaseException as exc:
        proc.kill()
        _, err = proc.communicate()
        if isinstance(exc, subprocess.TimeoutExpired):
            raise ExecutorUnavailable(
                f"the Ray cluster at {address} did not answer within {timeout:g} s ({_last_line(err)})"
            ) from None
        raise
    for line in out.splitlines():
        message = _messages.validate_json(line)
        if message.kind == "connected":
            return ClusterSize(address=address, nodes=message.nodes, cpus=int(message.cpus))
        if message.kind == "unreachable":
            raise ExecutorUnavailable(f"the Ray cluster at {address} cannot be used: {message.message}")
    raise ExecutorUnavailable(
        f"the Ray driver ended (status {proc.returncode}) before reaching the cluster at {address}: "
        f"{_last_line(err)}"
    )


def _last_line(log: str | None) -> str:
    """The driver's last word on stderr, without Ray's `[time level pid tid]` prefix."""
    last = next((line for line in reversed((log or "").splitlines()) if line.strip()), "no output")
    return last.split("] ", 1)[1].strip() if last.startswith("[") and "] " in last else last.strip()


class RayExecutor:
    """Trains jobs on a Ray cluster: one CPU of some node per candidate, everything by value."""

    name = "ray"

    def __init__(
        self,
        address: str | None = None,
        *,
        log_path: Path | None = None,
        on_interrupt: Callable[[str], None] | None = None,
        reconnect_timeout: float = 3600.0,
        retry_every: float = 5.0,
    ):
        if importlib.util.find_spec("ray") is None:
            raise ExecutorUnavailable(RAY_MISSING)
        self.address = cluster_address(address)
        self.log_path = log_path
        self.on_interrupt = on_interrupt
        self.reconnect_timeout = reconnect_timeout
        self.retry_every = retry_every

    def run(
        self, jobs: Sequence[CandidateJob], progress: Progress | None = None, gate: Gate | None = None
    ) -> list[CandidateResult]:
        pending = dict(enumerate(jobs))
        results: dict[int, CandidateResult] = {}
        lost_since: float | None = None
        while pending:
            connected, why = self._drive(_Batch(self, pending, results, progress, gate))
            if not pending:
                break
            if connected or lost_since is None:
                lost_since = time.monotonic()
                if connected and self.on_interrupt is not None:
                    self.on_interrupt(why)
                print(f"ray: {why}; waiting for the cluster at {self.address}", file=sys.stderr)
            if time.monotonic() - lost_since > self.reconnect_timeout:
                raise ExecutorUnavailable(
                    f"the Ray cluster at {self.address} was out of reach for {self.reconnect_timeout:g} s "
                    f"({why}); {len(pending)} candidates of the round are unfinished"
                )
            time.sleep(self.retry_every)
        return [results[index] for index in range(len(jobs))]

    def _drive(self, batch: _Batch) -> tuple[bool, str]:
        """One driver, until it ends: whether it reached the cluster, and why it ended early if it did."""
        log = open(self.log_path, "ab") if self.log_path else subprocess.DEVNULL  # noqa: SIM115
        proc = subprocess.Popen(
            [sys.executable, "-m", DRIVER_MODULE],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=log,
            env=child_env(),
            text=True,
            start_new_session=True,  # a Ctrl-C reaches the host alone, which cancels in order
        )
        try:
            # stdin stays open: its end (the host cancelling, or dying) tells the driver to cancel; the
            # gate's answers go there meanwhile.
            request = DriverRequest(address=self.address, jobs=batch.pending, gated=batch.gate is not None)
            batch.send(proc, request)
            for line in proc.stdout:
                batch.handle(proc, _messages.validate_json(line))
            status = proc.wait()
            with batch.writing:
                proc.stdin.close()
        except BaseException:
            self._cancel(proc)
            raise
        finally:
            if log is not subprocess.DEVNULL:
                log.close()
        why = batch.why
        if batch.pending and not why:
            why = f"the Ray driver ended (status {status}) with {len(batch.pending)} candidates unfinished"
        return batch.connected, why

    def _keep(self, job: CandidateJob, outcome: CandidateOutcome) -> CandidateResult:
        if job.recording is not None and outcome.segments:
            folder = Path(job.recording.segment_dir)
            folder.mkdir(parents=True, exist_ok=True)
            for segment in outcome.segments:
                path = folder / Path(segment.name).name
                write_atomic(path, segment.data)
                self._send_live(job, path)
        if job.keep_policy and outcome.policy is not None:
            target = Path(job.keep_policy)
            target.parent.mkdir(parents=True, exist_ok=True)
            write_atomic(target, outcome.policy)
        return outcome.result

    @staticmethod
    def _send_live(job: CandidateJob, segment: Path) -> None:
        # The viewer the host streams to is the host's; a remote worker cannot reach it, so its
        # candidates reach the viewer from here, a segment at a time.
        if job.recording.live_url is None:
            return
        try:
            import rerun as rr

            stream = live_stream(job.recording.recording_id, job.recording.live_url)
            if stream is not None:
                rr.send_chunks(list(read_chunks(segment)), recording=stream)
        except Exception as exc:
            warnings.warn(f"rerun: live viewer dropped: {exc}", RuntimeWarning, stacklevel=2)

    @staticmethod
    def _cancel(proc: subprocess.Popen) -> None:
        if proc.poll() is None:
            print("ray: cancelling the remote candidates", file=sys.stderr)
        with contextlib.suppress(OSError):
            proc.stdin.close()
        proc.stdin = None
        try:
            proc.communicate(timeout=CANCEL_SECONDS)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


class _Batch:
    """A batch on the cluster, across its drivers: what is pending, what came back, the gate's answers."""

    def __init__(self, executor: RayExecutor, pending, results, progress: Progress | None, gate: Gate | None):
        self.executor, self.pending, self.results = executor, pending, results
        self.progress, self.gate = progress, gate
        self.connected, self.why = False, ""
        self.writing = threading.Lock()
        """Held to write a line on the driver's stdin (answers come from threads of their own)."""

    def send(self, proc: subprocess.Popen, message) -> None:
        with self.writing, contextlib.suppress(OSError, ValueError):  # a driver gone is seen by its end
            proc.stdin.write(message.model_dump_json() + "\n")
            proc.stdin.flush()

    def handle(self, proc: subprocess.Popen, message) -> None:
        kind, index = message.kind, getattr(message, "index", None)
        if kind == "connected":
            self.connected = True
        elif kind == "unreachable":
            self.why = message.message
        elif kind == "progress" and self.progress is not None and index in self.pending:
            self.progress(self.pending[index].file, message.timesteps, message.total)
        elif kind == "scored" and self.gate is not None and index in self.pending:
            # A rung may wait for other candidates: each answer on a thread of its own.
            threading.Thread(target=self._answer, args=(proc, message), daemon=True).start()
        elif kind == "retrying":
            print(f"ray: {self.pending[index].file}: {message.message}", file=sys.stderr)
        elif kind in ("finished", "failed") and index in self.pending:
            job = self.pending.pop(index)
            done = self.executor._keep(job, message.outcome) if kind == "finished" else _failed(job, message)
            self.results[index] = done
            if self.gate is not None:
                self.gate.leave(index)

    def _answer(self, proc: subprocess.Popen, scored: Scored) -> None:
        point = ScoringPoint(scored.point, scored.points, scored.units, tuple(scored.curve))
        verdict = self.gate.decide(scored.index, point)
        answer = Answer(
            index=scored.index,
            point=scored.point,
            stop=verdict.stop,
            rule=self.gate.rule,
            reason=verdict.reason,
        )
        self.send(proc, answer)


def _failed(job: CandidateJob, report: Failed) -> CandidateResult:
    """A job that came back without an outcome, as the candidate's named failure."""
    import tasks

    budget = tasks.make(job.task_id).spec.profile(job.profile)
    return CandidateResult(
        task=job.task_id,
        file=job.file,
        seed=job.seed,
        profile=profile_label(job.profile, job.timesteps, budget.timesteps),
        score=None,
        error=CandidateError(kind=report.failure, message=report.message, traceback=report.traceback),
        code_sha=code_sha(job.code),
        seconds=report.seconds,
        executor=f"ray:{report.node}",
    )
