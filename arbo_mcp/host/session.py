"""The schedule `none`'s launch: one agent session for the whole search, instead of one run per round.

The host launches the session when a round opens and none is running; the agent commits a round with
`commit_round` (round.json turns `evaluating`), waits with `wait_for_next_round`, and goes on. A round
ends at that hand-over, when the session exits, or at the round timeout, which kills the session's
process group (the next round launches another). When the search is done the host publishes `done`,
gives the agent `GRACE_S` to leave, then kills its group. A session runs in the same sandbox as a
round's agent run, with a scratch folder (its MCP config files) that lives as long as it does; what it
could write is swept for setuid and setgid bits after each round it proposed and when it ends
(`leftovers.py`).

Journal: `agent_started` with `session` when a session starts, `session_ended` whenever the host sees
it end (exited, killed at a timeout, stopped at the end of the search or when the host stops on an
error), so a resume kills a session only if the crash orphaned it. Tokens: each round's `agent_done`
records what the session's output reported since the previous round (see `Session.usage_since`), and
`session_ended` what it reported after that (its exit summary).
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from arbo_mcp.host.agents import AgentOutcome, AgentView, Launch, kill_group, parse_usage, read_transcript
from arbo_mcp.host.agents.launch import spawn
from arbo_mcp.host.agents.leftovers import agent_writable, clear_setid_left
from arbo_mcp.host.journal import AgentStarted, Journal, JournalEntry, SessionEnded
from arbo_mcp.workspace import HostEvent, RoundFileError, RunLayout, TokenUsage, read_round

GRACE_S = 30.0
"""How long a session may take to leave after the run is done, before its group is killed."""
POLL_S = 0.5

LaunchOf = Callable[[Path], tuple[Launch, dict[str, str], AgentView | None]]
"""Given the session's scratch folder: its command, environment and sandbox view."""


@dataclass
class Session:
    """An agent launched once for many rounds; the host polls it between rounds."""

    proc: subprocess.Popen
    log_file: Path
    scratch: Path
    started: float
    writable: list[Path]
    """What it could write that outlives it (leftovers.py), swept after each of its rounds and its end."""
    reported: TokenUsage | None = None
    """The tokens its output reported at the end of the previous round."""

    @property
    def pgid(self) -> int:
        return self.proc.pid

    def exited(self) -> int | None:
        """Its exit status if it has ended, else None."""
        return self.proc.poll()

    def kill(self) -> None:
        kill_group(self.proc.pid)
        self.proc.wait()

    def stop(self, grace: float) -> int | None:
        """Let it end by itself for up to `grace` seconds (the run is done), then kill its group."""
        try:
            returncode: int | None = self.proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            returncode = None
        self.kill()
        how = "killed at the end of the run" if returncode is None else f"exit status {returncode}"
        with open(self.log_file, "ab") as log:
            log.write(f"\n[arbo] agent session {how}, {time.monotonic() - self.started:.1f} s\n".encode())
        return returncode

    def usage_since(self, agent: str) -> TokenUsage | None:
        """The tokens its output reported since the previous call (the baseline moves on)."""
        total = parse_usage(agent, read_transcript(self.log_file))
        before, self.reported = self.reported, total or self.reported
        if total is None or before is None:
            return total
        return TokenUsage(
            prompt_tokens=_less(total.prompt_tokens, before.prompt_tokens),
            completion_tokens=_less(total.completion_tokens, before.completion_tokens),
        )


def _less(now: int | None, then: int | None) -> int | None:
    return None if now is None or then is None else max(0, now - then)


def handed_over(layout: RunLayout, n: int) -> bool:
    """True once commit_round has handed round `n` to the host (round.json says `evaluating`)."""
    try:
        current = read_round(layout)
    except RoundFileError:
        return False
    return current.round == n and current.state == "evaluating"


def kill_orphan(journal: Journal, record: Callable[[JournalEntry], JournalEntry], n: int) -> None:
    """After a crash, before round `n`: kill the last session the journal does not show ended, and
    record that it ended."""
    entries = journal.entries
    starts = [i for i, e in enumerate(entries) if isinstance(e, AgentStarted) and e.session]
    if starts and not any(isinstance(e, SessionEnded) for e in entries[starts[-1] + 1 :]):
        pgid = entries[starts[-1]].pgid
        kill_group(pgid)
        record(SessionEnded(round=n, pgid=pgid, returncode=None))


class Sessions:
    """The host's one session at a time: `propose` plays a round with it, `end` closes the search."""

    def __init__(
        self,
        agent: str,
        layout: RunLayout,
        record: Callable[[JournalEntry], JournalEntry],
        event: Callable[[int, HostEvent], None],
    ):
        self.agent, self.layout, self.record, self.event = agent, layout, record, event
        self.current: Session | None = None
        self.round = 0
        """The round the session is proposing (or proposed last)."""

    @property
    def running(self) -> bool:
        return self.current is not None

    def propose(self, n: int, launch_of: LaunchOf, prompt_file: Path, timeout: float) -> AgentOutcome:
        """Round `n` proposed by the session, launched now (see `LaunchOf`) if none runs; returns how
        the round's proposing ended."""
        self.round = n
        if self.current is not None and (code := self.current.exited()) is not None:
            self._ended(n, code)
            if code != 0:
                message = (
                    f"The agent session exited with status {code} between rounds and was launched again."
                )
                self.event(n, HostEvent(kind="agent_error", message=message))
        if self.current is None:
            self.current = self._launch(n, launch_of, prompt_file)
        session = self.current
        started = time.monotonic()
        returncode: int | None = 0
        timed_out = ended = False
        while not handed_over(self.layout, n):
            if (code := session.exited()) is not None:
                returncode, ended = code, True
                break
            if time.monotonic() - started >= timeout:
                session.kill()
                returncode, timed_out, ended = None, True, True
                break
            time.sleep(POLL_S)
        usage = session.usage_since(self.agent)
        if ended:
            self._ended(n, returncode)
        else:
            self._clear_setid(n, session)
        return AgentOutcome(returncode, timed_out, time.monotonic() - started, usage)

    def end(self, n: int, publish_done: Callable[[], None]) -> None:
        """The search ends with round `n`: publish `done`, let the session leave, and journal that it
        ended, with the tokens it reported on the way out (counted in round `n`)."""
        if self.current is None:
            return
        publish_done()
        self._ended(n, self.current.stop(GRACE_S))

    def kill(self) -> None:
        """The host stops on an error: the session must not outlive it."""
        if self.current is not None:
            self.current.kill()
            self._ended(self.round, None)

    def _launch(self, n: int, launch_of: LaunchOf, prompt_file: Path) -> Session:
        # The session's config files live as long as the session, outside host/ (the agent never sees it).
        scratch = Path(tempfile.mkdtemp(prefix=f"arbo-session-{self.layout.root.name}-r{n:03d}-"))
        try:
            command, env, view = launch_of(scratch)
            log_file = self.layout.logs / f"session_{n:03d}.log"
            writable = agent_writable(self.layout.workspace, view, command.scratch)
            with spawn(command, prompt_file, log_file, env, view) as (proc, _):
                session = Session(proc, log_file, scratch, time.monotonic(), writable)
        except BaseException:
            shutil.rmtree(scratch, ignore_errors=True)
            raise
        self.record(AgentStarted(round=n, pgid=proc.pid, session=True))
        return session

    def _ended(self, n: int, returncode: int | None) -> None:
        session, self.current = self.current, None
        assert session is not None
        kill_group(session.pgid)  # whatever it left running in its group
        late = session.usage_since(self.agent)
        spent = late is not None and bool(late.prompt_tokens or late.completion_tokens)
        tokens = late if spent else None
        self._clear_setid(n, session)
        self.record(SessionEnded(round=n, pgid=session.pgid, returncode=returncode, tokens=tokens))
        shutil.rmtree(session.scratch, ignore_errors=True)

    def _clear_setid(self, n: int, session: Session) -> None:
        event = clear_setid_left(session.writable, self.layout.workspace)
        if event is not None:
            self.event(n, event)
