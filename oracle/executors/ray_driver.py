"""The Ray driver: the only module of the project that imports ray. Run by the host as a child process.

`python -m oracle.executors.ray_driver` reads one `DriverRequest` line on stdin, connects to the
cluster, reports its size (with no jobs, that is all it does), runs each job as a task of one CPU
(`train`, which the workers import from the installed package), and writes `DriverMessage` lines on
stdout until every job has finished. Workers report their progress to a `ProgressBoard` actor, which
this process drains and forwards; so do gated jobs their scoring points, and they wait on the board for
the answer that the host's gate sends on this process's stdin (oracle/executors/jobs.py draws it).

Faults: a task whose worker dies (killed, its node lost, out of memory) runs once more, on another
node where there is one, then is reported `killed`. The end of stdin (the host's Ctrl-C, or the host's
death) cancels every task with `force=True` (Ray kills the worker and its children) and runs `clean`
on every node, since a killed task leaves its scratch dir behind.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import sys
import threading
import time
from typing import Any

import ray
from ray.exceptions import GetTimeoutError, RayTaskError, TaskCancelledError
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from oracle.executors.jobs import (
    Answer,
    Cancelled,
    CandidateJob,
    CandidateOutcome,
    Connected,
    DriverRequest,
    Failed,
    Finished,
    Progressed,
    Retrying,
    Scored,
    Started,
    Unreachable,
)
from oracle.executors.worker import clean_scratch, run_job, scratch_root
from oracle.gates import ScoringPoint

DRAIN_EVERY = 0.5
"""Seconds between two drains of the progress board."""


@ray.remote(num_cpus=0)
class ProgressBoard:
    """Workers post events here (fire and forget); the driver takes them in batches. A gated job asks
    for the host's answer at a scoring point here too, and waits (an async actor: many may wait)."""

    def __init__(self) -> None:
        self._events: list[dict[str, Any]] = []
        self._answers: dict[tuple[int, int], dict[str, Any]] = {}
        self._answered: dict[tuple[int, int], asyncio.Event] = {}

    async def post(self, event: dict[str, Any]) -> None:
        self._events.append(event)

    async def drain(self) -> list[dict[str, Any]]:
        events, self._events = self._events, []
        return events

    async def decide(self, answer: dict[str, Any]) -> None:
        key = (answer["index"], answer["point"])
        self._answers[key] = answer
        self._answered.setdefault(key, asyncio.Event()).set()

    async def answer(self, index: int, point: int) -> dict[str, Any]:
        event = self._answered.setdefault((index, point), asyncio.Event())
        await event.wait()
        return self._answers[(index, point)]


@ray.remote(num_cpus=1, max_retries=0)
def train(index: int, attempt: int, job: CandidateJob, board: Any, gated: bool = False) -> CandidateOutcome:
    """One job on the worker this task landed on."""
    node = ray.get_runtime_context().get_node_id()
    board.post.remote(Started(index=index, attempt=attempt, node=node, pid=os.getpid()).model_dump())

    def progress(file: str, timesteps: int, total: int) -> None:
        board.post.remote(Progressed(index=index, timesteps=timesteps, total=total).model_dump())

    def ask(point: ScoringPoint) -> Answer:
        scored = Scored(
            index=index, point=point.index, points=point.points, units=point.units, curve=list(point.curve)
        )
        board.post.remote(scored.model_dump())
        # Blocking in ray.get lends this task's CPU to the cluster until the host answers.
        return Answer.model_validate(ray.get(board.answer.remote(index, point.index)))

    return run_job(job, executor=f"ray:{node}", progress=progress, ask=ask if gated else None)


@ray.remote(num_cpus=0, max_retries=0)
def clean() -> int:
    """Remove the scratch dirs that dead jobs left on this node."""
    return clean_scratch(scratch_root())


class _Driver:
    def __init__(self, out: Any, request: DriverRequest):
        self.out = out
        self.jobs = request.jobs
        self.gated = request.gated
        self.cancelled = threading.Event()
        self.board: Any = None
        self.running: dict[Any, tuple[int, int]] = {}  # task ref -> (job index, attempt)
        self.node_of: dict[int, str] = {}
        self.started_at: dict[int, float] = {}

    def emit(self, message: Any) -> None:
        self.out.write(message.model_dump_json() + "\n")
        self.out.flush()

    def run(self) -> int:
        nodes = _alive_nodes()
        cpus = sum(n["Resources"].get("CPU", 0) for n in nodes)
        if not cpus:
            self.emit(Unreachable(message="the cluster has no CPUs: start a worker node with --num-cpus"))
            return 3
        self.emit(Connected(nodes=len(nodes), cpus=cpus))
        if not self.jobs:
            return 0  # a question about the cluster's size (`cluster_size`), not a batch
        if self.cancelled.is_set():
            return self.cancel()
        self.board = ProgressBoard.options(
            scheduling_strategy=NodeAffinitySchedulingStrategy(
                ray.get_runtime_context().get_node_id(), soft=True
            )
        ).remote()
        for index in sorted(self.jobs):
            self.submit(index, attempt=1)
        last_drain = 0.0
        while self.running:
            if self.cancelled.is_set():
                return self.cancel()
            ready, _ = ray.wait(list(self.running), num_returns=1, timeout=DRAIN_EVERY)
            if time.monotonic() - last_drain >= DRAIN_EVERY or ready:
                self.drain()
                last_drain = time.monotonic()
            for ref in ready:
                self.collect(ref)
        return 0

    def submit(self, index: int, attempt: int, avoid: str | None = None) -> None:
        options: dict[str, Any] = {}
        others = [n["NodeID"] for n in _alive_nodes() if n["Resources"].get("CPU") and n["NodeID"] != avoid]
        if avoid is not None and others:
            options["scheduling_strategy"] = NodeAffinitySchedulingStrategy(others[0], soft=True)
        ref = train.options(**options).remote(index, attempt, self.jobs[index], self.board, self.gated)
        self.running[ref] = (index, attempt)
        self.started_at.setdefault(index, time.monotonic())

    def drain(self) -> None:
        try:
            events = ray.get(self.board.drain.remote(), timeout=10)
        except GetTimeoutError:
            return
        for event in events:
            if event["kind"] == "started":
                self.node_of[event["index"]] = event["node"]
                self.emit(Started.model_validate(event))
            elif event["kind"] == "scored":
                self.emit(Scored.model_validate(event))
            else:
                self.emit(Progressed.model_validate(event))

    def answer(self, answer: Answer) -> None:
        """Hand the host's answer to the job waiting for it (the board keeps it for a job run again)."""
        if self.board is not None:
            self.board.decide.remote(answer.model_dump())

    def collect(self, ref: Any) -> None:
        index, attempt = self.running.pop(ref)
        try:
            outcome = ray.get(ref)
        except RayTaskError as exc:  # our own code failed on the worker: the oracle's fault
            self.emit(
                Failed(
                    index=index,
                    node=self.node_of.get(index, "unknown"),
                    failure="internal",
                    message="the oracle failed on the Ray worker",
                    traceback=str(exc),
                    seconds=time.monotonic() - self.started_at[index],
                )
            )
        except ray.exceptions.RayError as exc:  # the worker died: killed, node lost, out of memory
            self.drain()
            node = self.node_of.get(index, "unknown")
            first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            if attempt == 1:
                self.emit(Retrying(index=index, message=f"its worker on node {node} died ({first_line})"))
                self.submit(index, attempt=2, avoid=node)
            else:
                self.emit(
                    Failed(
                        index=index,
                        node=node,
                        failure="killed",
                        message=f"the Ray worker training it died on both attempts, last on node {node} "
                        f"({first_line})",
                        seconds=time.monotonic() - self.started_at[index],
                    )
                )
        else:
            self.drain()
            self.emit(Finished(index=index, outcome=outcome))

    def cancel(self) -> int:
        refs = list(self.running)
        for ref in refs:
            ray.cancel(ref, force=True)
        for ref in refs:
            with contextlib.suppress(TaskCancelledError, ray.exceptions.RayError):
                ray.get(ref, timeout=30)
        nodes = [n["NodeID"] for n in _alive_nodes()]
        cleaners = [
            clean.options(scheduling_strategy=NodeAffinitySchedulingStrategy(node, soft=False)).remote()
            for node in nodes
        ]
        ray.get(cleaners, timeout=60)
        self.emit(Cancelled(nodes_cleaned=len(nodes)))
        return 0


def _alive_nodes() -> list[dict[str, Any]]:
    return [n for n in ray.nodes() if n.get("Alive")]


def _why(exc: BaseException) -> str:
    """An exception and its causes, joined (first and last line of each: Ray nests tracebacks in its
    messages); with what to do about a refused token."""
    parts, texts, seen = [], [], exc
    while seen is not None and len(parts) < 4:
        text = str(seen).strip()
        lines = text.splitlines() or [""]
        ends = lines[0] if len(lines) == 1 else f"{lines[0]} ... {lines[-1].strip()}"
        parts.append(f"{type(seen).__name__}: {ends}".strip())
        texts.append(text)
        seen = seen.__cause__ or seen.__context__
    why = ", caused by ".join(parts)
    if any("Authentication" in t or "AuthToken" in t for t in texts):
        why += (
            "; the cluster wants a token: set RAY_AUTH_MODE=token and RAY_AUTH_TOKEN_PATH (or "
            "RAY_AUTH_TOKEN) as on its nodes (docs/cluster.md)"
        )
    return why


def _answers_until_end_of_input(driver: _Driver) -> None:
    # After the request, the host's stdin lines are its gate's answers. It closes our stdin to cancel
    # (Ctrl-C), and so does a host that dies.
    for line in sys.stdin:
        driver.answer(Answer.model_validate_json(line))
    driver.cancelled.set()


def main() -> int:
    # Messages go out on the real stdout; whatever Ray or a library prints goes to stderr (the log).
    out = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    request = DriverRequest.model_validate_json(sys.stdin.readline())
    driver = _Driver(out, request)
    threading.Thread(target=_answers_until_end_of_input, args=(driver,), daemon=True).start()
    try:
        ray.init(address=request.address, log_to_driver=False, logging_level=logging.WARNING)
    except Exception as exc:
        driver.emit(Unreachable(message=_why(exc)))
        return 3
    try:
        return driver.run()
    finally:
        ray.shutdown()


if __name__ == "__main__":
    sys.exit(main())
