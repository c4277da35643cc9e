"""Executors: where a round's candidates train. `local` (a pool on this machine, the default) or `ray`
(the nodes of a Ray cluster). Only `oracle.executors.ray_driver` imports ray, in a child process."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Literal, Protocol

from oracle.executors.batch import evaluate_batch
from oracle.executors.jobs import CandidateOutcome
from oracle.executors.local import LocalExecutor
from oracle.executors.ray_host import ClusterSize, RayExecutor, cluster_address, cluster_size
from oracle.gates import Gate
from oracle.job import CandidateJob, Progress
from oracle.results import CandidateResult

ExecutorKind = Literal["local", "ray"]
EXECUTOR_KINDS: tuple[ExecutorKind, ...] = ("local", "ray")


class Executor(Protocol):
    """Trains and scores jobs; the results come back in the jobs' order, each saying where it trained.
    With a `gate`, job i's scoring points are put to `gate` as candidate i (oracle/gates.py)."""

    name: str

    def run(
        self, jobs: Sequence[CandidateJob], progress: Progress | None = None, gate: Gate | None = None
    ) -> list[CandidateResult]: ...


def make_executor(
    kind: ExecutorKind,
    *,
    address: str | None = None,
    log_path: Path | None = None,
    on_interrupt: Callable[[str], None] | None = None,
    reconnect_timeout: float | None = None,
) -> Executor:
    """The executor `kind`; for `ray`, the cluster at `address` (default: $RAY_ADDRESS, else the
    cluster started on this machine with `ray start`)."""
    if kind == "local":
        return LocalExecutor()
    if kind == "ray":
        options = {} if reconnect_timeout is None else {"reconnect_timeout": reconnect_timeout}
        return RayExecutor(address, log_path=log_path, on_interrupt=on_interrupt, **options)
    raise ValueError(f"executor {kind!r}: use one of {', '.join(EXECUTOR_KINDS)}")


__all__ = [
    "EXECUTOR_KINDS",
    "CandidateJob",
    "CandidateOutcome",
    "ClusterSize",
    "Executor",
    "ExecutorKind",
    "LocalExecutor",
    "RayExecutor",
    "cluster_address",
    "cluster_size",
    "evaluate_batch",
    "make_executor",
]
