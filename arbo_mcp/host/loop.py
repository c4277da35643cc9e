"""The trusted round loop of `arbo run`: the round protocol of DESIGN.md, over the run's journal.

Each round walks the same states, each journalled before the host acts on it:

```
 round_opened ─▶ proposing ─▶ agent_done ─▶ commit_validated ─▶ evaluation_done ─▶ observation_prepared ─▶ line
 (mode from ψ)   (round.json    (proposing.py)  (round.json says     (round_evaluation.py)  (observation.py:    appended,
                  proposing)                     evaluating; commit                          decision, budget,   mirrored
                                                 check)                                      tokens)
```

so `resume` after a crash at any point picks the round up where it stopped: an agent that already
committed is not relaunched, a validated commit is not re-read, a journalled evaluation is not
retrained, an appended line is not appended again. (A candidate that finished training before a crash
in the middle of its round's evaluation is trained again: the result cache serves only code an earlier
round of the log scored.) The observation log alone holds the budget counts and the acceptance record.

The host trusts only what it wrote (integrity.py): the journal is signed with the run's key; each
observation line's hash is journalled before the line is appended, so resume checks every line of the
log against the signed journal; the result cache is signed with the same key. Whatever else changes
the log or the journal while the host runs, the host puts its own copy back and records the event.

The pieces: `creation.create_run` makes a run; `Host` plays it.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from pathlib import Path

import tasks
from arbo_mcp.host.agents import kill_group
from arbo_mcp.host.commit_check import CommitCheck, check_round_commit
from arbo_mcp.host.creation import create_run
from arbo_mcp.host.errors import HostError
from arbo_mcp.host.executor_options import ExecutorOptions
from arbo_mcp.host.fresh_workspace import FreshWorkspace
from arbo_mcp.host.integrity import (
    JOURNAL_RESTORED,
    LOG_RESTORED,
    check_log_against_journal,
    mirror_is_stale_prefix,
    restore_mirror,
)
from arbo_mcp.host.journal import (
    AgentDone,
    AgentStarted,
    CommitValidated,
    EvaluationDone,
    HostEventRecorded,
    Journal,
    JournalEntry,
    ObservationPrepared,
    RoundOpened,
)
from arbo_mcp.host.key import load_key
from arbo_mcp.host.observation import incumbent_of, observation_of
from arbo_mcp.host.proposing import Proposer, check_sandbox
from arbo_mcp.host.recording import RunRecording
from arbo_mcp.host.rerun_options import RerunOptions
from arbo_mcp.host.round_evaluation import RoundEvaluator
from arbo_mcp.host.round_progress import RoundProgress
from arbo_mcp.host.runconfig import read_run_toml
from arbo_mcp.host.session import Sessions, kill_orphan
from arbo_mcp.host.spending import Spent
from arbo_mcp.shared.vocabulary import NO_STEERING
from arbo_mcp.workspace import (
    CandidateRecord,
    HostEvent,
    Incumbent,
    Mode,
    Observation,
    ObservationLog,
    ObservationLogError,
    RoundState,
    RunLayout,
    WorkspaceRepo,
    line_hash,
    write_round,
)
from arbo_mcp.workspace.round_archive import scored_commits
from arbo_mcp.workspace.steering import schedule_plan, steering_prompt
from tasks.rollout import view_of

__all__ = ["Host", "LoopProgress", "create_run", "incumbent_of"]

APPEND_TRIES = 3


class LoopProgress:
    """What the loop reports while it runs; the CLI draws progress bars from it. Does nothing here."""

    def round_started(self, round: int, mode: Mode) -> None: ...

    def candidates_started(self, files: list[str], timesteps: int) -> None: ...

    def candidate_progress(self, file: str, done: int, total: int) -> None: ...

    def round_done(self, observation: Observation) -> None: ...


class Host:
    """One run's trusted side. `run()` plays rounds until the samples, the attempts or the training are
    spent (host/spending.py)."""

    def __init__(
        self,
        root: Path,
        progress: LoopProgress | None = None,
        rerun: RerunOptions | None = None,
        executor: ExecutorOptions | None = None,
    ):
        self.layout = RunLayout(Path(root).resolve())
        self.config = read_run_toml(self.layout.run_toml)
        self.task = tasks.make(self.config.task)
        # The task decides one part of what is served: whether it records trajectories to read.
        self.variant = self.config.variant.for_task(self.task.spec.records_trajectories)
        self.progress = progress or LoopProgress()
        check_sandbox(self.config)
        self.key = load_key(self.layout.key)
        self.journal = Journal(self.layout.journal, self.key)
        self.sessions = Sessions(self.config.agent, self.layout, self._journal, self._event)
        self.log = ObservationLog(self.layout.observations)
        self.observations = self.log.read()
        # (Under --history none from the round archive: a crash may have left the workspace mid-reset.)
        with scored_commits(self.layout) as repo:
            self.bootstrap_sha = repo.bootstrap_sha
        # --history none: each round's workspace is a fresh copy of the bootstrap, the rounds archived.
        self.fresh = (
            FreshWorkspace(self.layout, self.bootstrap_sha, self.task.spec.agent_facts(self.config.profile))
            if self.variant.fresh_workspace
            else None
        )
        self.recording = self._recording(rerun or RerunOptions())
        self.proposer = Proposer(
            self.config, self.layout, self.task, self.bootstrap_sha, self.sessions, self._journal
        )
        self.evaluator = RoundEvaluator(
            self.config,
            self.layout,
            self.key,
            executor or ExecutorOptions(),
            self.journal,
            self.recording,
        )

    def _recording(self, rerun: RerunOptions) -> RunRecording | None:
        if not rerun.enabled:
            return None
        metric = self.task.spec.metric.key
        return RunRecording.for_run(self.layout.root, self.config.run_id, metric, rerun, view_of(self.task))

    # The run's state, all of it derived from the observation log.

    @property
    def samples_used(self) -> int:
        return self.observations[-1].samples_used if self.observations else 0

    @property
    def attempts_used(self) -> int:
        return self.observations[-1].attempts_used if self.observations else 0

    @property
    def spent(self) -> Spent:
        return Spent.of(self.observations)

    @property
    def finished(self) -> bool:
        return self.spent.finished(self.config)

    @property
    def incumbent(self) -> Incumbent | None:
        return incumbent_of(self.observations)

    def run(self) -> list[Observation]:
        """Recover from any crash, play rounds until the budget is spent, publish the final state."""
        self._recover()
        if self.recording is not None:
            self.recording.start(self.observations)
        try:
            while not self.finished:
                self._play(len(self.observations) + 1)
        finally:
            self.sessions.kill()  # only a session still running after an error
        if self.recording is not None:
            self.recording.close(self.observations)
        last = self.observations[-1]
        self._publish_done(last.round, last.mode)
        return self.observations

    def _recover(self) -> None:
        check_log_against_journal(self.log, self.journal)
        rounds = len(self.observations)
        if self.variant.mirror and mirror_is_stale_prefix(self.log, self.layout):
            self.log.mirror_to(self.layout.mirror)  # a crash between the append and the mirror
        started = self.journal.last(AgentStarted, rounds + 1)
        if started is not None and not started.session and self.journal.last(AgentDone, rounds + 1) is None:
            kill_group(started.pgid)  # an agent orphaned by the crash must not commit any more
        kill_orphan(self.journal, self._journal, rounds + 1)  # a session outlives its rounds

    # One round: each step journalled before the next, and skipped on resume once journalled.

    def _play(self, n: int) -> None:
        self._check_mirror(n)
        opened = self.journal.last(RoundOpened, n)
        if opened is None:
            opened = self._open(n)
        mode: Mode = opened.mode
        self.progress.round_started(n, mode)
        check = self._commit_of(n, opened)
        if self.fresh is not None:
            self.fresh.keep(n, check.commit)
        evaluated = self.journal.last(EvaluationDone, n)
        if evaluated is None:
            evaluated = self._journal(EvaluationDone(round=n, results=self._evaluate(n, mode, check)))
        if self.sessions.running and self.spent.after(evaluated.results).finished(self.config):
            self.sessions.end(n, lambda: self._publish_done(n, mode))
        self._append(n, check, evaluated.results)
        if self.variant.mirror:
            self.log.mirror_to(self.layout.mirror)
        if self.recording is not None:
            self.recording.round_done(self.observations)
        self.progress.round_done(self.observations[-1])

    def _open(self, n: int) -> RoundOpened:
        # ψ fixes the round's mode from the acceptance record (an empty one where the agent is shown no
        # results: a mode that follows the record would tell it); commits will count from today's heads.
        shown = self.variant.results_shown
        mode = self.config.schedule.mode_of(
            n,
            [shown and o.decision == "accepted" for o in self.observations],
            [o.mode for o in self.observations],
            shown and self.incumbent is not None,
        )
        if self.fresh is not None:
            self.fresh.reset()
        with WorkspaceRepo(self.layout, self.bootstrap_sha) as repo:
            return self._journal(RoundOpened(round=n, mode=mode, base_heads=repo.branch_heads()))

    def _commit_of(self, n: int, opened: RoundOpened) -> CommitCheck:
        # The round's proposing, then its commit as the host checked it (journalled once).
        validated = self.journal.last(CommitValidated, n)
        if validated is None:
            if self.journal.last(AgentDone, n) is None:
                self._propose(n, opened.mode, opened.base_heads)
            write_round(self.layout, self._round_state(n, opened.mode, "evaluating", deadline=None))
            self._check_mirror(n)
            validated = self._journal(self._validate(n, opened))
        return CommitCheck(
            commit=validated.commit,
            branch=validated.branch,
            parent=validated.parent,
            files=validated.files,
            events=validated.events,
        )

    def _propose(self, n: int, mode: Mode, base_heads: dict[str, str]) -> None:
        if self.proposer.committed_before_crash(n, base_heads):
            return
        deadline = datetime.now(UTC) + timedelta(seconds=self.config.round_timeout)
        state = self._round_state(n, mode, "proposing", deadline=deadline)
        write_round(self.layout, state)
        self.proposer.propose(n, state, base_heads)

    def _validate(self, n: int, opened: RoundOpened) -> CommitValidated:
        with WorkspaceRepo(self.layout, self.bootstrap_sha) as repo:
            check = check_round_commit(
                repo,
                base_heads=opened.base_heads,
                candidate_dir=RunLayout.iteration_name(n),
                mode=opened.mode,
                n_max=self.config.n_max,
                samples_left=self.config.budget - self.samples_used,
                variant=self.variant,
            )
        return CommitValidated(
            round=n,
            commit=check.commit,
            branch=check.branch,
            parent=check.parent,
            files=check.files,
            events=check.events,
        )

    def _evaluate(self, n: int, mode: Mode, check: CommitCheck) -> list[CandidateRecord]:
        # The oracle takes candidate code from the commit, not the working tree.
        if not check.files:
            return []
        with WorkspaceRepo(self.layout, self.bootstrap_sha) as repo:
            batch = [(path, repo.read_file_at(check.commit, path)) for path in check.files]
        total = self.task.spec.profile(self.config.profile).timesteps
        self.progress.candidates_started(check.files, total)
        # Each candidate's progress reaches the agent too, in the evaluating round's file.
        evaluating = self._round_state(n, mode, "evaluating", deadline=None)
        with RoundProgress(
            self.layout,
            evaluating,
            check.files,
            total,
            also=self.progress.candidate_progress,
            publish=self.variant.results_shown,  # a candidate that stops early has failed
        ) as progress:
            records, events = self.evaluator.evaluate(n, batch, self.observations, progress)
        for event in events:
            self._event(n, event)
        return records

    def _append(self, n: int, check: CommitCheck, records: list[CandidateRecord]) -> None:
        # The line's hash is journalled (signed) before the line is written: that is what lets resume
        # tell the host's lines from anyone else's.
        for _ in range(APPEND_TRIES):
            if self.journal.restore():  # now, so that the event is in this round's line
                self._event(n, JOURNAL_RESTORED)
            if self.log.restore():
                self._event(n, LOG_RESTORED)
            observation = observation_of(check, records, self.journal.for_round(n), self.observations)
            line = self.log.line_for(observation)
            self._journal(ObservationPrepared(round=n, head=line_hash(line)))
            previous = self.log.head
            try:
                self.log.append(observation)
            except ObservationLogError:
                continue  # changed again between the check and the append: put it back and retry
            self.observations.append(observation.model_copy(update={"prev_sha256": previous}))
            return
        raise HostError(
            f"{self.log.path} was changed by another process {APPEND_TRIES} times while the host appended "
            f"round {n}: stop whatever writes it, then resume the run (round {n} is journalled and will not "
            "be trained again)"
        )

    # Records: the journal (with its restore check), round.json, the workspace mirror.

    def _check_mirror(self, n: int) -> None:
        if not self.variant.mirror:
            return  # no-observations: the workspace holds no copy of the log to restore
        event = restore_mirror(self.log, self.layout)
        if event is not None:
            self._event(n, event)

    def _event(self, n: int, event: HostEvent) -> None:
        self._journal(HostEventRecorded(round=n, host_event=event))

    def _journal(self, entry: JournalEntry) -> JournalEntry:
        self.journal.append(entry)
        if self.journal.restored:
            self.journal.append(HostEventRecorded(round=entry.round, host_event=JOURNAL_RESTORED))
        return entry

    def _publish_done(self, n: int, mode: Mode) -> None:
        write_round(
            self.layout,
            self._round_state(n, mode, "done", deadline=None).model_copy(
                update={"samples_used": self.samples_used, "attempts_used": self.attempts_used}
            ),
        )

    def _steering(self, n: int, mode: Mode) -> str:
        # What is true of this run now: its incumbent, and what its schedule does with the rounds left.
        left = min(self.config.max_attempts - self.attempts_used, self.config.budget - self.samples_used)
        plan = schedule_plan(self.config.schedule, n, max(1, left), self.variant)
        return steering_prompt(
            mode,
            bootstrap_sha=self.bootstrap_sha,
            incumbent=self._shown_incumbent,
            plan=plan,
            variant=self.variant,
        )

    @property
    def _shown_incumbent(self) -> Incumbent | None:
        return self.incumbent if self.variant.results_shown else None

    def _round_state(self, n: int, mode: Mode, state: str, deadline: datetime | None) -> RoundState:
        last = (
            self.observations[-1].condensed() if self.variant.bounded_context and self.observations else None
        )
        steering = "" if mode == NO_STEERING else self._steering(n, mode)
        return RoundState(
            round=n,
            mode=mode,
            steering_prompt=steering,
            state=state,
            candidate_dir=RunLayout.iteration_name(n),
            n_max=self.config.n_max,
            samples_used=self.samples_used,
            samples_max=self.config.budget,
            attempts_used=self.attempts_used,
            attempts_max=self.config.max_attempts,
            trained_used=self.spent.trained if self.variant.results_shown else None,
            train_max=self.config.train_budget,
            bootstrap_sha=self.bootstrap_sha,
            incumbent=self._shown_incumbent,
            deadline=deadline,
            last_round=last,
        )
