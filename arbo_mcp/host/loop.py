"""The trusted round loop of `arbo run`: schedule, proposer, commit check, oracle, acceptance, journal.

Each round walks the same states, each journalled before the host acts on it, so `resume` after a crash
at any point picks the round up where it stopped: an agent that already committed is not relaunched,
a validated commit is not re-read, a journalled evaluation is not retrained, an appended line is not
appended again. (A candidate that finished training before a crash in the middle of its round's
evaluation is trained again: the result cache serves only code an earlier round of the log scored.)
The observation log alone holds the budget counts and the acceptance record.

The host trusts only what it wrote. The journal is signed with the run's key; each observation line's
hash is journalled before the line is appended, so resume checks every line of the log against the
signed journal; the result cache is signed with the same key. Whatever else changes the log or the
journal while the host runs, the host puts its own copy back and records the event.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import tasks
from arbo_mcp.host.agents import (
    AgentOutcome,
    AgentView,
    Launch,
    ServerSpec,
    agent_env,
    build_launch,
    kill_group,
    run_agent,
    sandbox,
)
from arbo_mcp.host.agents.kinds import refusal_without_sandbox
from arbo_mcp.host.agents.usage import parse_usage
from arbo_mcp.host.commit_check import CommitCheck, check_round_commit
from arbo_mcp.host.errors import HostError, UntrustedRecordError
from arbo_mcp.host.executor_options import ExecutorOptions
from arbo_mcp.host.journal import (
    AgentDone,
    AgentStarted,
    CommitValidated,
    EvaluationDone,
    EvaluationInterrupted,
    HostEventRecorded,
    Journal,
    JournalEntry,
    ObservationPrepared,
    RoundOpened,
    SessionEnded,
)
from arbo_mcp.host.key import create_key, load_key
from arbo_mcp.host.recording import RunRecording
from arbo_mcp.host.rerun_options import RerunOptions
from arbo_mcp.host.round_progress import RoundProgress
from arbo_mcp.host.runconfig import NONE, RunConfig, read_run_toml, uses_endpoint, write_run_toml
from arbo_mcp.host.session import Sessions, handed_over, kill_orphan
from arbo_mcp.workspace import (
    CandidateRecord,
    HostEvent,
    Incumbent,
    Mode,
    Observation,
    ObservationLog,
    ObservationLogError,
    Raw,
    RoundState,
    RunLayout,
    TokenUsage,
    WorkspaceRepo,
    init_workspace,
    line_hash,
    write_round,
    write_task_facts,
)
from arbo_mcp.workspace.prompts import (
    render_published_round,
    render_task_prompt,
    schedule_plan,
    steering_prompt,
)
from tasks.rollout import view_of

COMMIT_POLL_S = 0.5
APPEND_TRIES = 3
_RESTORED = {
    kind: HostEvent(
        kind=kind,
        message=f"The host's {what} was changed by another process; the host put its own copy back.",
    )
    for kind, what in (("journal_restored", "journal"), ("log_restored", "observation log"))
}


class LoopProgress:
    """What the loop reports while it runs; the CLI draws progress bars from it. Does nothing here."""

    def round_started(self, round: int, mode: Mode) -> None: ...

    def candidates_started(self, files: list[str], timesteps: int) -> None: ...

    def candidate_progress(self, file: str, done: int, total: int) -> None: ...

    def round_done(self, observation: Observation) -> None: ...


def create_run(runs_dir: Path, config: RunConfig) -> RunLayout:
    """Make `runs_dir/<run_id>/`: frozen run.toml, the workspace's bootstrap commit, private host/."""
    layout = RunLayout(Path(runs_dir) / config.run_id)
    task = tasks.make(config.task)
    task.spec.profile(config.profile)
    layout.root.mkdir(parents=True, exist_ok=False)
    for folder in (layout.host, layout.cache, layout.policies, layout.logs):
        folder.mkdir(parents=True, exist_ok=True)
    os.chmod(layout.host, 0o700)
    create_key(layout.key)
    write_run_toml(layout.run_toml, config)
    facts = task.spec.agent_facts(config.profile)
    task_md = render_task_prompt(
        facts,
        n_max=config.n_max,
        max_samples=config.budget,
        max_attempts=config.max_attempts,
        variant=config.variant,
    )
    init_workspace(layout, tasks.env_file(task).read_text(), task_md)
    write_task_facts(layout.task_facts, facts)
    if config.variant.mirror:
        ObservationLog(layout.observations).mirror_to(layout.mirror)
    return layout


class Host:
    """One run's trusted side. `run()` plays rounds until the samples or the attempts are spent."""

    def __init__(
        self,
        root: Path,
        progress: LoopProgress | None = None,
        rerun: RerunOptions | None = None,
        executor: ExecutorOptions | None = None,
    ):
        self.layout = RunLayout(Path(root).resolve())
        self.executor = executor or ExecutorOptions()
        self.config = read_run_toml(self.layout.run_toml)
        self.task = tasks.make(self.config.task)
        self.variant = self.config.variant.for_task(self.task.spec.records_trajectories)
        self.progress = progress or LoopProgress()
        refusal = refusal_without_sandbox(self.config)
        if refusal is not None:
            raise HostError(refusal)
        if self.config.isolation == "bwrap" and self.config.agent != NONE:
            found = sandbox.probe()
            if found.isolation != "bwrap":
                raise HostError(
                    f"this run's agents run in the bwrap sandbox, which is not available now: {found.reason}"
                )
        self.key = load_key(self.layout.key)
        self.journal = Journal(self.layout.journal, self.key)
        self.sessions = Sessions(self.config.agent, self.layout, self._journal, self._event)
        self.log = ObservationLog(self.layout.observations)
        self.observations = self.log.read()
        with WorkspaceRepo(self.layout) as repo:
            self.bootstrap_sha = repo.bootstrap_sha
        rerun = rerun or RerunOptions()
        self.recording = (
            RunRecording.for_run(
                self.layout.root, self.config.run_id, self.task.spec.metric.key, rerun, view_of(self.task)
            )
            if rerun.enabled
            else None
        )

    # The run's state, all of it derived from the observation log.

    @property
    def samples_used(self) -> int:
        return self.observations[-1].samples_used if self.observations else 0

    @property
    def attempts_used(self) -> int:
        return self.observations[-1].attempts_used if self.observations else 0

    @property
    def finished(self) -> bool:
        return self.samples_used >= self.config.budget or self.attempts_used >= self.config.max_attempts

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

    def _publish_done(self, n: int, mode: Mode) -> None:
        write_round(
            self.layout,
            self._round_state(n, mode, "done", deadline=None).model_copy(
                update={"samples_used": self.samples_used, "attempts_used": self.attempts_used}
            ),
        )

    def _recover(self) -> None:
        self._check_log_against_journal()
        rounds = len(self.observations)
        if self.variant.mirror and self._mirror_is_stale_prefix():
            self.log.mirror_to(self.layout.mirror)  # a crash between the append and the mirror
        started = self.journal.last(AgentStarted, rounds + 1)
        if started is not None and not started.session and self.journal.last(AgentDone, rounds + 1) is None:
            kill_group(started.pgid)  # an agent orphaned by the crash must not commit any more
        kill_orphan(self.journal, self._journal, rounds + 1)  # a session outlives its rounds

    def _check_log_against_journal(self) -> None:
        # Every line must be the one the host announced in its signed journal before appending it.
        announced = {e.round: e.head for e in self.journal.all(ObservationPrepared)}
        hashes = self.log.line_hashes()
        for number, digest in enumerate(hashes, start=1):
            if announced.get(number) == digest:
                continue
            what = (
                "is not the line the host wrote there (its SHA-256 differs from the one the signed journal recorded)"
                if number in announced
                else "was not written by this run's host (the signed journal announced no such line)"
            )
            good = f"lines 1-{number - 1} verify" if number > 1 else "no line verifies"
            raise UntrustedRecordError(
                f"{self.log.path} line {number} {what}. Nothing was changed and {good}: restore the file from a "
                f"backup, or remove line {number} and every later one, and resume again."
            )
        expected = max(announced, default=0)
        if len(hashes) < expected - 1:  # the last announced line may be missing: a crash before its append
            raise UntrustedRecordError(
                f"{self.log.path} holds {len(hashes)} lines but the signed journal recorded {expected}: lines "
                "were removed; restore the file from a backup and resume again."
            )
        self.log.verify()

    def _play(self, n: int) -> None:
        self._check_mirror(n)
        opened = self.journal.last(RoundOpened, n)
        if opened is None:
            steering = self.config.schedule.mode_of(
                n,
                [o.decision == "accepted" for o in self.observations],
                [o.mode for o in self.observations],
                self.incumbent is not None,
            )
            mode = steering or "none"
            with WorkspaceRepo(self.layout, self.bootstrap_sha) as repo:
                opened = self._journal(RoundOpened(round=n, mode=mode, base_heads=repo.branch_heads()))
        mode: Mode = opened.mode
        self.progress.round_started(n, mode)
        validated = self.journal.last(CommitValidated, n)
        if validated is None:
            if self.journal.last(AgentDone, n) is None:
                self._propose(n, mode, opened.base_heads)
            write_round(self.layout, self._round_state(n, mode, "evaluating", deadline=None))
            self._check_mirror(n)
            with WorkspaceRepo(self.layout, self.bootstrap_sha) as repo:
                check = check_round_commit(
                    repo,
                    base_heads=opened.base_heads,
                    candidate_dir=RunLayout.iteration_name(n),
                    mode=mode,
                    n_max=self.config.n_max,
                    samples_left=self.config.budget - self.samples_used,
                    variant=self.variant,
                )
            validated = self._journal(
                CommitValidated(
                    round=n,
                    commit=check.commit,
                    branch=check.branch,
                    parent=check.parent,
                    files=check.files,
                    events=check.events,
                )
            )
        check = CommitCheck(
            commit=validated.commit,
            branch=validated.branch,
            parent=validated.parent,
            files=validated.files,
            events=validated.events,
        )
        evaluated = self.journal.last(EvaluationDone, n)
        if evaluated is None:
            evaluated = self._journal(EvaluationDone(round=n, results=self._evaluate(n, check, mode)))
        if self.sessions.running and self._last_round(len(evaluated.results)):
            self.sessions.end(n, lambda: self._publish_done(n, mode))
        self._append(n, mode, check, evaluated.results)
        if self.variant.mirror:
            self.log.mirror_to(self.layout.mirror)
        if self.recording is not None:
            self.recording.round_done(self.observations)
        self.progress.round_done(self.observations[-1])

    def _append(self, n: int, mode: Mode, check: CommitCheck, records: list[CandidateRecord]) -> None:
        # The line's hash is journalled (signed) before the line is written: that is what lets resume
        # tell the host's lines from anyone else's.
        for _ in range(APPEND_TRIES):
            if self.journal.restore():  # now, so that the event is in this round's line
                self._event(n, _RESTORED["journal_restored"])
            if self.log.restore():
                self._event(n, _RESTORED["log_restored"])
            observation = self._observation(n, mode, check, records)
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

    def _propose(self, n: int, mode: Mode, base_heads: dict[str, str]) -> None:
        with WorkspaceRepo(self.layout, self.bootstrap_sha) as repo:
            committed_before_crash = bool(repo.commits_since(sorted(set(base_heads.values()))))
        if committed_before_crash:
            log_file = self.layout.logs / f"round_{n:03d}.log"
            usage = (
                parse_usage(self.config.agent, log_file.read_text(errors="replace"))
                if log_file.exists()
                else None
            )
            self._journal(
                AgentDone(round=n, returncode=None, timed_out=False, resumed=True, tokens=_tokens(usage))
            )
            return
        timeout = self.config.round_timeout
        deadline = datetime.now(UTC) + timedelta(seconds=timeout)
        state = self._round_state(n, mode, "proposing", deadline=deadline)
        write_round(self.layout, state)
        prompt = render_published_round(
            state, self.layout.task_md.read_text(), self.task.spec.metric.key, self.variant
        )
        prompt_file = self.layout.logs / f"round_{n:03d}.prompt.md"
        prompt_file.write_text(prompt)
        if self.config.agent == NONE:
            outcome = self._wait_for_commit(n, base_heads, timeout)
        elif self.variant.session:
            outcome = self.sessions.propose(
                n, lambda scratch: self._launch_of(n, prompt, scratch), prompt_file, timeout
            )
        else:
            outcome = self._launch(n, prompt, prompt_file, timeout)
        if outcome.timed_out:
            self._event(
                n,
                HostEvent(
                    kind="agent_timeout",
                    message=(
                        f"No commit arrived before the round timeout of {timeout:g} s."
                        if self.config.agent == NONE
                        else f"The agent was stopped at the round timeout of {timeout:g} s."
                    ),
                ),
            )
        elif outcome.returncode != 0:
            self._event(
                n,
                HostEvent(kind="agent_error", message=f"The agent exited with status {outcome.returncode}."),
            )
        self._journal(
            AgentDone(
                round=n,
                returncode=outcome.returncode,
                timed_out=outcome.timed_out,
                tokens=_tokens(outcome.usage),
            )
        )

    def _launch(self, n: int, prompt: str, prompt_file: Path, timeout: float) -> AgentOutcome:
        # The agent's config files go to a folder of the round's own, outside host/ (which the agent
        # never sees), removed when the round's agent run ends.
        scratch = Path(tempfile.mkdtemp(prefix=f"arbo-agent-{self.config.run_id}-r{n:03d}-"))
        try:
            return self._run_launch(n, prompt, prompt_file, timeout, scratch)
        finally:
            shutil.rmtree(scratch, ignore_errors=True)

    def _run_launch(
        self, n: int, prompt: str, prompt_file: Path, timeout: float, scratch: Path
    ) -> AgentOutcome:
        launch, env, view = self._launch_of(n, prompt, scratch)
        log_file = self.layout.logs / f"round_{n:03d}.log"
        outcome = run_agent(
            launch,
            prompt_file=prompt_file,
            log_file=log_file,
            timeout=timeout,
            env=env,
            view=view,
            on_start=lambda pid: self._journal(AgentStarted(round=n, pgid=pid)),
        )
        usage = parse_usage(self.config.agent, log_file.read_text(errors="replace"))
        return AgentOutcome(outcome.returncode, outcome.timed_out, outcome.seconds, usage)

    def _launch_of(
        self, n: int, prompt: str, scratch: Path
    ) -> tuple[Launch, dict[str, str], AgentView | None]:
        # One agent launch: its command, environment and sandbox (per round, or the session's).
        launch = build_launch(
            self.config,
            self.layout.root,
            self.layout.workspace,
            prompt,
            scratch,
            tasks.reference_reward_file(self.task),
        )
        run_vars = {
            "ARBO_RUN": str(self.layout.root),
            "ARBO_WORKSPACE": str(self.layout.workspace),
            "ARBO_ROUND": str(n),
            "ARBO_MCP_COMMAND": ServerSpec.stdio(
                self.layout.root, flags=self.variant.server_flags()
            ).shell_command,
            "ARBO_LAUNCH": "session" if self.variant.session else "round",
        }
        names = [*self.config.agent_env]
        if uses_endpoint(self.config.agent):
            names.append(self.config.api_key_env)
        env = agent_env(dict(os.environ), names, run_vars)
        view = None
        if self.config.isolation == "bwrap":
            home = env.get("HOME")
            # A path the user hands the agent by a variable (a config home, a key file) is the agent's own.
            own = [Path(env[v]) for v in self.config.agent_env if v in env and os.path.isabs(env[v])]
            view = AgentView(
                run_root=self.layout.root,
                workspace=self.layout.workspace,
                home=Path(home) if home else None,
                own=tuple(own),
            )
        return launch, env, view

    def _last_round(self, scored: int) -> bool:
        return (
            self.samples_used + scored >= self.config.budget
            or self.attempts_used + 1 >= self.config.max_attempts
        )

    def _wait_for_commit(self, n: int, base_heads: dict[str, str], timeout: float) -> AgentOutcome:
        # Persistent mode: whoever is connected to the server proposes; the round ends at its commit.
        # Without branch rules a round may hold several commits: its end is commit_round's hand-over.
        started = time.monotonic()
        while time.monotonic() - started < timeout:
            if self.variant.branch_discipline:
                with WorkspaceRepo(self.layout, self.bootstrap_sha) as repo:
                    ended = bool(repo.commits_since(sorted(set(base_heads.values()))))
            else:
                ended = handed_over(self.layout, n)
            if ended:
                return AgentOutcome(returncode=0, timed_out=False, seconds=time.monotonic() - started)
            time.sleep(COMMIT_POLL_S)
        return AgentOutcome(returncode=None, timed_out=True, seconds=time.monotonic() - started)

    def _evaluate(self, n: int, check: CommitCheck, mode: Mode) -> list[CandidateRecord]:
        if not check.files:
            return []
        import oracle  # the trusted side alone pays for torch and SB3

        with WorkspaceRepo(self.layout, self.bootstrap_sha) as repo:
            batch = [(path, repo.read_file_at(check.commit, path)) for path in check.files]
        profile = self.task.spec.profile(self.config.profile)
        self.progress.candidates_started(check.files, profile.timesteps)
        # A cache hit counts only for code an earlier round of this run's log scored; anything else trains.
        scored: dict[str, str] = {}
        for o in self.observations:
            for c in o.raw.candidates:
                scored.setdefault(c.code_sha, c.duplicate_of or c.file)
        cache = oracle.ResultCache(self.layout.cache, key=self.key, only=frozenset(scored))
        evaluating = self._round_state(n, mode, "evaluating", deadline=None)
        with RoundProgress(
            self.layout, evaluating, check.files, profile.timesteps, also=self.progress.candidate_progress
        ) as progress:
            results = oracle.evaluate_batch(
                self.config.task,
                batch,
                seed=self.config.seed,
                profile=self.config.profile,
                cache=cache,
                progress=progress,
                recordings=[self.recording.candidate(n, f) for f in check.files] if self.recording else None,
                executor=self._executor(n),
            )
        for name in dict.fromkeys(cache.rejected):
            self._event(
                n,
                HostEvent(
                    kind="cache_entry_rejected",
                    message=f"The result cache entry {name} is not signed by this run's host; it was ignored "
                    "and its candidate trained.",
                ),
            )
        records = []
        for result in results:
            record = CandidateRecord.model_validate(result.model_dump())
            if record.duplicate:
                first = scored.get(record.code_sha) or next(
                    r.file for r in records if r.code_sha == record.code_sha
                )
                record = record.model_copy(update={"duplicate_of": first})
            records.append(record)
        return records

    def _executor(self, n: int):
        import oracle

        if self.executor.kind == "local":
            return None  # evaluate_batch's own pool
        return oracle.make_executor(
            self.executor.kind,
            address=self.executor.ray_address,
            log_path=self.layout.logs / "ray-driver.log",
            on_interrupt=lambda why: self.journal.append(EvaluationInterrupted(round=n, reason=why)),
            reconnect_timeout=self.executor.reconnect_timeout,
        )

    def _observation(
        self, n: int, mode: Mode, check: CommitCheck, records: list[CandidateRecord]
    ) -> Observation:
        events = [e.host_event for e in self.journal.for_round(n) if isinstance(e, HostEventRecorded)]
        events += check.events
        attempts = self.attempts_used + 1
        samples = self.samples_used + len(records)
        done = self.journal.last(AgentDone, n)
        tokens = _sum_tokens(
            done.tokens if done is not None else None,
            *(e.tokens for e in self.journal.for_round(n) if isinstance(e, SessionEnded)),
        )
        if check.commit is None:
            return Observation(
                round=n,
                mode=mode,
                decision="no_commit",
                reward=None,
                samples_used=samples,
                attempts_used=attempts,
                events=events,
                tokens=tokens,
            )
        scores = [r.score for r in records if r.ok]
        reward = max(scores) if scores else None
        incumbent = self.incumbent
        accepted = reward is not None and (incumbent is None or reward > incumbent.score)
        return Observation(
            round=n,
            mode=mode,
            decision="accepted" if accepted else "rejected",
            reward=reward,
            commit=check.commit,
            branch=check.branch,
            parent=check.parent,
            samples_used=samples,
            attempts_used=attempts,
            raw=Raw(candidates=records),
            events=events,
            tokens=tokens,
        )

    def _check_mirror(self, n: int) -> None:
        if not self.variant.mirror:
            return  # no-observations: the workspace holds no copy of the log to restore
        if self.log.restore_mirror(self.layout.mirror):
            self._event(
                n,
                HostEvent(
                    kind="mirror_restored",
                    message="The workspace copy of the observations did not match the host's log and was restored.",
                    file=str(self.layout.mirror.relative_to(self.layout.workspace)),
                ),
            )

    def _mirror_is_stale_prefix(self) -> bool:
        mirror = self.layout.mirror
        if mirror.is_symlink() or not mirror.is_file() or self.log.check_mirror(mirror):
            return False
        copy = mirror.read_bytes()
        whole = self.log.path.read_bytes() if self.log.path.exists() else b""
        return len(copy) < len(whole) and whole.startswith(copy) and (not copy or copy.endswith(b"\n"))

    def _event(self, n: int, event: HostEvent) -> None:
        self._journal(HostEventRecorded(round=n, host_event=event))

    def _journal(self, entry: JournalEntry) -> JournalEntry:
        self.journal.append(entry)
        if self.journal.restored:
            self.journal.append(
                HostEventRecorded(round=entry.round, host_event=_RESTORED["journal_restored"])
            )
        return entry

    def _steering(self, n: int, mode: Mode) -> str:
        # What is true of this run now: its incumbent, and what its schedule does with the rounds left.
        left = min(self.config.max_attempts - self.attempts_used, self.config.budget - self.samples_used)
        plan = schedule_plan(self.config.schedule, n, max(1, left))
        return steering_prompt(mode, bootstrap_sha=self.bootstrap_sha, incumbent=self.incumbent, plan=plan)

    def _round_state(self, n: int, mode: Mode, state: str, deadline: datetime | None) -> RoundState:
        last = (
            self.observations[-1].condensed() if self.variant.bounded_context and self.observations else None
        )
        return RoundState(
            round=n,
            mode=mode,
            steering_prompt="" if mode == "none" else self._steering(n, mode),
            state=state,
            candidate_dir=RunLayout.iteration_name(n),
            n_max=self.config.n_max,
            samples_used=self.samples_used,
            samples_max=self.config.budget,
            attempts_used=self.attempts_used,
            attempts_max=self.config.max_attempts,
            bootstrap_sha=self.bootstrap_sha,
            incumbent=self.incumbent,
            deadline=deadline,
            last_round=last,
        )


def _tokens(usage) -> TokenUsage | None:
    if usage is None:
        return None
    return TokenUsage(prompt_tokens=usage.prompt_tokens, completion_tokens=usage.completion_tokens)


def _sum_tokens(*parts: TokenUsage | None) -> TokenUsage | None:
    # A round's tokens: its agent_done's, plus a session's exit summary when the session ended in it.
    known = [p for p in parts if p is not None]
    if len(known) <= 1:
        return known[0] if known else None

    def total(values: list[int | None]) -> int | None:
        return None if None in values else sum(v for v in values if v is not None)

    return TokenUsage(
        prompt_tokens=total([p.prompt_tokens for p in known]),
        completion_tokens=total([p.completion_tokens for p in known]),
    )


def incumbent_of(observations: list[Observation]) -> Incumbent | None:
    """The best candidate of the latest accepted round (the acceptance rule makes it the best so far)."""
    incumbent = None
    for observation in observations:
        if observation.decision == "accepted":
            best = max((c for c in observation.raw.candidates if c.ok), key=lambda c: c.score)
            incumbent = Incumbent(file=best.file, score=best.score, commit=observation.commit)
    return incumbent
