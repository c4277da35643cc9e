"""The proposing step of a round: the run's agent plays it, and the journal records how that ended.

The round is already published (`round.json` says `proposing`, with its deadline). Then, by the run's
`--agent` kind (`arbo_mcp.host.agents.kinds`):

- `none` (persistent): nobody is launched; whoever is connected to the server proposes, and the round
  ends at its commit (its `commit_round` hand-over where there are no branch rules), or at the timeout;
- the schedule `none`'s session: one agent launched for many rounds (`session.py`);
- otherwise one agent run per round, in the sandbox, in its own process group (`agent_started`), its
  output in `host/logs/round_NNN.log` and its config files in a temporary folder of its own, outside
  `host/`, removed when the run ends; killed at the round timeout.

The prompt is built from the host's own TASK.md (`creation.task_prompt`), never the workspace's. Once
an agent is done, whatever it could write is swept for setuid and setgid bits (`agents/leftovers.py`).

Journal: `agent_started` when a launched run starts, `host_event` for a timeout, a failed exit or a
setuid bit cleared, `agent_done` with the tokens its output reported (the end of it: `read_transcript`). A commit found from before a crash stands in for a
new run (`agent_done` with `resumed`): an agent that committed is never launched again for its round.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import tasks
from arbo_mcp.host.agents import (
    AgentOutcome,
    AgentView,
    Launch,
    ServerSpec,
    agent_env,
    agent_sandbox,
    build_launch,
    read_transcript,
    run_agent,
    view_for,
)
from arbo_mcp.host.agents.kinds import kind_of, refusal_without_sandbox
from arbo_mcp.host.agents.leftovers import agent_writable, clear_setid_left
from arbo_mcp.host.creation import task_prompt
from arbo_mcp.host.errors import HostError
from arbo_mcp.host.journal import AgentDone, AgentStarted, HostEventRecorded, JournalEntry
from arbo_mcp.host.runconfig import RunConfig
from arbo_mcp.host.session import Sessions, handed_over
from arbo_mcp.workspace import HostEvent, RoundState, RunLayout, WorkspaceRepo
from arbo_mcp.workspace.prompts import render_published_round

COMMIT_POLL_S = 0.5
"""How often the host looks for a persistent agent's commit."""


def check_sandbox(config: RunConfig) -> None:
    """Refuse to play a run whose agent would run unsandboxed with a shell, or whose sandbox is gone."""
    refusal = refusal_without_sandbox(config)
    if refusal is not None:
        raise HostError(refusal)
    if config.isolation == "bwrap" and kind_of(config.agent).launcher is not None:
        found = agent_sandbox.probe()
        if found.isolation != "bwrap":
            raise HostError(
                f"this run's agents run in the bwrap sandbox, which is not available now: {found.reason}"
            )


class Proposer:
    """Plays the proposing step of the run's rounds with its agent, journalling each."""

    def __init__(
        self,
        config: RunConfig,
        layout: RunLayout,
        task: tasks.Task,
        bootstrap_sha: str,
        sessions: Sessions,
        record: Callable[[JournalEntry], JournalEntry],
    ):
        self.config, self.layout, self.task, self.bootstrap_sha = config, layout, task, bootstrap_sha
        self.sessions, self.record = sessions, record
        self.kind = kind_of(config.agent)
        self.variant = config.variant
        # The host's own TASK.md (creation.py), read once: never the workspace's, which the agent owns.
        self.task_md = task_prompt(layout, config, task)

    def committed_before_crash(self, n: int, base_heads: dict[str, str]) -> bool:
        """If round `n` already holds a commit (its agent committed before the host crashed), journal
        that as its `agent_done`, with the tokens its saved output reports, and say so."""
        with WorkspaceRepo(self.layout, self.bootstrap_sha) as repo:
            if not repo.commits_since(sorted(set(base_heads.values()))):
                return False
        log_file = self._log_file(n)
        usage = self.kind.usage(read_transcript(log_file)) if log_file.exists() else None
        # The launch that committed is gone with the crash: its scratch folders (a baseline's state in
        # the run directory) are swept with the whole run directory.
        self._clear_setid(n, self._view(self._env(n)), (self.layout.root,))
        self.record(AgentDone(round=n, returncode=None, timed_out=False, resumed=True, tokens=usage))
        return True

    def propose(self, n: int, state: RoundState, base_heads: dict[str, str]) -> None:
        """Round `n`, published as `state`, proposed by the run's agent; journals how it ended."""
        timeout = self.config.round_timeout
        prompt = render_published_round(state, self.task_md, self.task.spec.metric.key, self.variant)
        prompt_file = self.layout.logs / f"round_{n:03d}.prompt.md"
        prompt_file.write_text(prompt)
        if self.kind.launcher is None:
            outcome = self._wait_for_commit(n, base_heads, timeout)
            self._clear_setid(n, None)  # an agent of the user's: the workspace is what the host knows of
        elif self.variant.session:
            outcome = self.sessions.propose(
                n, lambda scratch: self.launch_of(n, prompt, scratch), prompt_file, timeout
            )
        else:
            outcome = self._launch(n, prompt, prompt_file, timeout)
        event = self._ending(outcome, timeout)
        if event is not None:
            self.record(HostEventRecorded(round=n, host_event=event))
        self.record(
            AgentDone(
                round=n, returncode=outcome.returncode, timed_out=outcome.timed_out, tokens=outcome.usage
            )
        )

    def launch_of(
        self, n: int, prompt: str, scratch: Path
    ) -> tuple[Launch, dict[str, str], AgentView | None]:
        """One agent launch for round `n`: its command, environment and sandbox view (per round, or the
        session's), its config files written into `scratch`."""
        launch = build_launch(
            self.config,
            self.layout.root,
            self.layout.workspace,
            prompt,
            scratch,
            tasks.reference_reward_file(self.task),
        )
        env = self._env(n)
        return launch, env, self._view(env)

    def _env(self, n: int) -> dict[str, str]:
        return agent_env(dict(os.environ), self._passed_variables(), self._run_variables(n))

    def _clear_setid(self, n: int, view: AgentView | None, scratch: tuple[Path, ...] = ()) -> None:
        # Whatever the agent could write, swept for setuid and setgid bits once it is done (leftovers.py).
        paths = agent_writable(self.layout.workspace, view, scratch)
        event = clear_setid_left(paths, self.layout.workspace)
        if event is not None:
            self.record(HostEventRecorded(round=n, host_event=event))

    def _ending(self, outcome: AgentOutcome, timeout: float) -> HostEvent | None:
        # A timeout or a failed exit is recorded in the round's line.
        if outcome.timed_out:
            message = (
                f"No commit arrived before the round timeout of {timeout:g} s."
                if self.kind.launcher is None
                else f"The agent was stopped at the round timeout of {timeout:g} s."
            )
            return HostEvent(kind="agent_timeout", message=message)
        if outcome.returncode != 0:
            return HostEvent(
                kind="agent_error", message=f"The agent exited with status {outcome.returncode}."
            )
        return None

    def _launch(self, n: int, prompt: str, prompt_file: Path, timeout: float) -> AgentOutcome:
        # The agent's config files go to a folder of the round's own, outside host/ (which the agent
        # never sees), removed when the round's agent run ends.
        scratch = Path(tempfile.mkdtemp(prefix=f"arbo-agent-{self.config.run_id}-r{n:03d}-"))
        launch: Launch | None = None
        view: AgentView | None = None
        try:
            launch, env, view = self.launch_of(n, prompt, scratch)
            log_file = self._log_file(n)
            outcome = run_agent(
                launch,
                prompt_file=prompt_file,
                log_file=log_file,
                timeout=timeout,
                env=env,
                view=view,
                on_start=lambda pid: self.record(AgentStarted(round=n, pgid=pid)),
            )
            usage = self.kind.usage(read_transcript(log_file))
            self._clear_setid(n, view, launch.scratch)
            return AgentOutcome(outcome.returncode, outcome.timed_out, outcome.seconds, usage)
        except BaseException:
            # The host stops (Ctrl-C, an error): nothing the agent left keeps its bits meanwhile.
            own = () if launch is None else launch.scratch
            clear_setid_left(agent_writable(self.layout.workspace, view, own), self.layout.workspace)
            raise
        finally:
            shutil.rmtree(scratch, ignore_errors=True)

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

    def _passed_variables(self) -> list[str]:
        # The host's variables the agent sees: those the user named, and an endpoint client's API key.
        names = [*self.config.agent_env]
        if self.kind.endpoint:
            names.append(self.config.api_key_env)
        return names

    def _run_variables(self, n: int) -> dict[str, str]:
        return {
            "ARBO_RUN": str(self.layout.root),
            "ARBO_WORKSPACE": str(self.layout.workspace),
            "ARBO_ROUND": str(n),
            "ARBO_MCP_COMMAND": ServerSpec.stdio(
                self.layout.root, flags=self.variant.server_flags()
            ).shell_command,
            "ARBO_LAUNCH": "session" if self.variant.session else "round",
        }

    def _view(self, env: dict[str, str]) -> AgentView | None:
        # What the agent sees in the sandbox (agent_view.py): its workspace, a fresh HOME with its CLI's
        # config, the paths its --agent-env variables name; None when it runs unsandboxed.
        if self.config.isolation != "bwrap":
            return None
        return view_for(
            self.config.agent, self.layout.root, self.layout.workspace, env, self.config.agent_env
        )

    def _log_file(self, n: int) -> Path:
        return self.layout.logs / f"round_{n:03d}.log"
