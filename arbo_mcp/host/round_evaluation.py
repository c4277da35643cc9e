"""A round's candidates through the oracle, host side: what the cache may serve, and which are repeats.

The host reads the candidates from the round's commit and hands them to the oracle (`oracle_batch`, the
one call into it), with the run's signed result cache. A cache hit counts only for code an earlier round
of this run's own log scored (`scored_codes`): anything else trains, even if an entry for it exists
(a candidate that finished before a crash mid-round trains again). A cache entry not signed with the
run's key is ignored and named in an event. A repeat (code already scored, in this round or an
earlier one) comes back from the oracle marked `duplicate`; the host names the file it repeats
(`duplicate_of`). A Ray executor that loses its cluster mid-round journals `evaluation_interrupted`.

Under `--prune median|halving` the oracle gets the stopping rule and its evidence (`pruning`): the
acceptance curves of the run's fully trained candidates of the rounds before this one, read from the
host's own log, so a resumed round is given the same evidence and stops the same candidates. Under
`--prune none` it gets none, and every candidate trains its whole profile, as before the option existed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from arbo_mcp.host.executor_options import ExecutorOptions
from arbo_mcp.host.journal import EvaluationInterrupted, Journal
from arbo_mcp.host.recording import RunRecording
from arbo_mcp.host.runconfig import RunConfig
from arbo_mcp.workspace import CandidateRecord, HostEvent, Observation, RunLayout

Progress = Callable[[str, int, int], None]


def scored_codes(observations: list[Observation]) -> dict[str, str]:
    """Each code hash the log scored, with the file that scored it first (a repeat's original)."""
    scored: dict[str, str] = {}
    for observation in observations:
        for candidate in observation.raw.candidates:
            scored.setdefault(candidate.code_sha, candidate.duplicate_of or candidate.file)
    return scored


def named_duplicates(records: list[CandidateRecord], scored: dict[str, str]) -> list[CandidateRecord]:
    """`records` with each repeat naming the file it repeats: of an earlier round, else of this one."""
    named: list[CandidateRecord] = []
    for record in records:
        if record.duplicate:
            first = scored.get(record.code_sha) or next(
                r.file for r in named if r.code_sha == record.code_sha
            )
            record = record.model_copy(update={"duplicate_of": first})
        named.append(record)
    return named


def cache_rejections(names: list[str]) -> list[HostEvent]:
    """One event per cache entry the oracle ignored because this run's host did not sign it."""
    return [
        HostEvent(
            kind="cache_entry_rejected",
            message=f"The result cache entry {name} is not signed by this run's host; it was ignored "
            "and its candidate trained.",
        )
        for name in dict.fromkeys(names)
    ]


class RoundEvaluator:
    """Evaluates one round's candidates for the run's `Host`."""

    def __init__(
        self,
        config: RunConfig,
        layout: RunLayout,
        key: bytes,
        executor: ExecutorOptions,
        journal: Journal,
        recording: RunRecording | None,
    ):
        self.config, self.layout, self.key, self.executor = config, layout, key, executor
        self.journal, self.recording = journal, recording

    def evaluate(
        self, n: int, batch: list[tuple[str, str]], observations: list[Observation], progress: Progress
    ) -> tuple[list[CandidateRecord], list[HostEvent]]:
        """Round `n`'s candidates, given as (file, code): their records in file order, and the events to
        record (cache entries refused). `progress` is told (file, timesteps done, timesteps in all) as
        each candidate trains."""
        import oracle  # the trusted side alone pays for torch and SB3

        scored = scored_codes(observations)
        cache = oracle.ResultCache(self.layout.cache, key=self.key, only=frozenset(scored))
        results = self.oracle_batch(n, batch, cache, progress, self.pruning(observations))
        events = cache_rejections(cache.rejected)
        records = [CandidateRecord.model_validate(result.model_dump()) for result in results]
        return named_duplicates(records, scored), events

    def pruning(self, observations: list[Observation]) -> Any:
        """The oracle's `Pruning` for a round after `observations`: the run's rule and the curves of the
        candidates those rounds trained fully; None under `--prune none`."""
        if self.config.prune == "none":
            return None
        import oracle
        import tasks

        key = tasks.make(self.config.task).spec.metric.key
        earlier = [c for o in observations for c in o.raw.candidates]
        return oracle.Pruning(self.config.prune, history=oracle.fully_trained_curves(earlier, key))

    def oracle_batch(
        self, n: int, batch: list[tuple[str, str]], cache: Any, progress: Progress, pruning: Any = None
    ) -> list[Any]:
        """The one call into the oracle: train and score `batch`, the cache around it, under `pruning`."""
        import oracle
        from oracle.executors import evaluate_batch

        config = self.config
        jobs = [
            oracle.CandidateJob(
                task_id=config.task,
                code=code,
                file=file,
                seed=config.seed,
                profile=config.profile,
                recording=self.recording.candidate(n, file) if self.recording else None,
            )
            for file, code in batch
        ]
        return evaluate_batch(
            jobs, cache=cache, progress=progress, executor=self._executor(n), pruning=pruning
        )

    def _executor(self, n: int) -> Any:
        from oracle.executors import make_executor

        if self.executor.kind == "local":
            return None  # evaluate_batch's own pool
        return make_executor(
            self.executor.kind,
            address=self.executor.ray_address,
            log_path=self.layout.logs / "ray-driver.log",
            on_interrupt=lambda why: self.journal.append(EvaluationInterrupted(round=n, reason=why)),
            reconnect_timeout=self.executor.reconnect_timeout,
        )
