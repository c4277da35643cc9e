"""The write tools: branches, this round's candidates and notes, the round's one commit, and the wait.

Nothing here trains, evaluates or writes observations. Writes happen only while the round is
`proposing`, one at a time (the state's write lock), and only where the guard allows.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Collection
from typing import Annotated, TypeVar

import anyio
from mcp.server.mcpserver import Context, MCPServer
from mcp.server.mcpserver.exceptions import ToolError
from mcp_types import ToolAnnotations
from pydantic import Field

from arbo_mcp.server import files, guard
from arbo_mcp.server.models import CheckoutResult, CommitResult, MergeResult, WaitResult, WriteResult
from arbo_mcp.server.offer import tool_registrar
from arbo_mcp.server.reads import current_round, refusals
from arbo_mcp.server.state import RunState, lifespan_state
from arbo_mcp.workspace import (
    MAIN,
    NothingToCommitError,
    RoundFileError,
    RoundState,
    WorkspaceRepo,
    read_round,
    write_round,
)
from arbo_mcp.workspace.variants import Variant

WRITE = ToolAnnotations(read_only_hint=False, destructive_hint=False, open_world_hint=False)
REPLACING = ToolAnnotations(
    read_only_hint=False, destructive_hint=True, idempotent_hint=True, open_world_hint=False
)
WAIT = ToolAnnotations(read_only_hint=True, open_world_hint=False)

T = TypeVar("T")


def proposing_round(state: RunState) -> RoundState:
    """The current round, if the agent may still write to it."""
    round_state = current_round(state)
    if round_state.state != "proposing":
        raise ToolError(
            f"Round {round_state.round} is {round_state.state}: writes and commit_round are allowed only "
            "while a round is proposing; call wait_for_next_round for the next one."
        )
    return round_state


def round_subject(number: int) -> str:
    return f"Round {number}:"


async def in_repo(state: RunState, work: Callable[[WorkspaceRepo], T]) -> T:
    """`work` on the workspace's repository while the round is proposing: one write at a time (the
    state's write lock), off the event loop (git costs what the working tree holds), with the guard's
    refusals turned into the agent's errors."""
    async with state.write_lock:
        proposing_round(state)

        def run() -> T:
            with refusals(), state.repo() as repo:
                return work(repo)

        return await anyio.to_thread.run_sync(run)


def register(server: MCPServer, variant: Variant, state_fields: Collection[str] | None = None) -> None:
    """Add the write tools `variant` serves to `server`; candidates are checked against the task's
    `state_fields` where they are known (the task's facts file)."""
    tool = tool_registrar(server, variant)
    disciplined = variant.branch_discipline

    @tool(annotations=WRITE, when=disciplined)
    async def checkout(
        ctx: Context,
        branch: Annotated[
            str, Field(description="'main', or 'explore/<name>' (created from the bootstrap commit if new).")
        ],
    ) -> CheckoutResult:
        """Switch to main (exploit) or explore/<name> (explore; a new one starts at the bootstrap commit, not
        main). Uncommitted files come along."""

        def switch(repo: WorkspaceRepo) -> CheckoutResult:
            name = guard.check_branch(branch)
            created = name != MAIN and name not in repo.branch_heads()
            if created:
                repo.create_explore_branch(name)
            else:
                repo.checkout(name)
            return CheckoutResult(branch=repo.current_branch(), created=created, head=repo.head_sha())

        return await in_repo(lifespan_state(ctx), switch)

    @tool(annotations=WRITE, name="checkout", when=not disciplined)
    async def checkout_any(
        ctx: Context,
        branch: Annotated[str, Field(description="Any branch name, e.g. 'main' or 'try/bonus'.")],
    ) -> CheckoutResult:
        """Switch to any branch, creating it from the current commit if new (this run has no branch rules).
        Uncommitted files come along."""

        def switch(repo: WorkspaceRepo) -> CheckoutResult:
            created = repo.switch_any(guard.check_any_branch(branch))
            return CheckoutResult(branch=repo.current_branch(), created=created, head=repo.head_sha())

        return await in_repo(lifespan_state(ctx), switch)

    @tool(annotations=WRITE, when=disciplined)
    async def merge(
        ctx: Context,
        branch: Annotated[str, Field(description="The explore/<name> branch to fold into main.")],
    ) -> MergeResult:
        """Fold an explore branch into main (check out main first). A conflict in analysis.md takes the
        branch's version; any other aborts and says where."""

        def fold(repo: WorkspaceRepo) -> MergeResult:
            name = guard.check_branch(branch)
            return MergeResult(merged=name, commit=repo.merge(name))

        return await in_repo(lifespan_state(ctx), fold)

    @tool(annotations=WRITE, name="merge", when=not disciplined)
    async def merge_any(
        ctx: Context,
        branch: Annotated[str, Field(description="The branch to fold into the checked-out one.")],
    ) -> MergeResult:
        """Fold any branch into the checked-out one. A conflict in analysis.md takes the merged branch's
        version; any other aborts and says where."""

        def fold(repo: WorkspaceRepo) -> MergeResult:
            name = guard.check_any_branch(branch)
            return MergeResult(merged=name, commit=repo.merge_into_current(name))

        return await in_repo(lifespan_state(ctx), fold)

    @tool(annotations=REPLACING)
    async def write_candidate(
        ctx: Context,
        index: Annotated[
            int, Field(ge=1, description="Candidate number, 1 to N_max: writes reward<index>.py.")
        ],
        code: Annotated[
            str, Field(description="The whole Python file, defining compute_reward(state, action).")
        ],
    ) -> WriteResult:
        """Write this round's reward<index>.py (replacing it). Checked at once without running: valid Python,
        a top-level def compute_reward(state, action), no state key env.py does not document. A refused
        file costs nothing.

        An extra parameter of compute_reward needs a default; a key the code computes at run time is not
        judged."""
        state = lifespan_state(ctx)
        async with state.write_lock:
            round_state = proposing_round(state)
            with refusals():
                name = guard.candidate_filename(index, round_state.n_max)
                text = guard.check_code_size(code)
                files.check_candidate(text, state_fields)
                relative = f"{round_state.candidate_dir}/{name}"
                target = guard.resolve_write_path(state.workspace, round_state.candidate_dir, relative)
                replaced = files.write_file(target, text)
        return WriteResult(path=relative, bytes=len(text.encode("utf-8")), replaced=replaced)

    @tool(annotations=REPLACING)
    async def write_analysis(
        ctx: Context,
        text: Annotated[
            str, Field(description="The whole of analysis.md: evidence, one hypothesis per candidate.")
        ],
    ) -> WriteResult:
        """Overwrite analysis.md, this round's belief: the evidence used and one hypothesis per candidate
        (what it changes, what you expect of the metric and the terms)."""
        state = lifespan_state(ctx)
        async with state.write_lock:
            round_state = proposing_round(state)
            with refusals():
                body = guard.check_analysis_size(text)
                target = guard.resolve_write_path(
                    state.workspace, round_state.candidate_dir, guard.ANALYSIS_FILE
                )
                replaced = files.write_file(target, body)
        return WriteResult(path=guard.ANALYSIS_FILE, bytes=len(body.encode("utf-8")), replaced=replaced)

    @tool(annotations=WRITE, when=variant.belief)
    async def commit_round(
        ctx: Context,
        message: Annotated[
            str, Field(max_length=500, description="One line saying what this round tries.")
        ] = "candidates and analysis",
    ) -> CommitResult:
        """The round's one commit: its candidate folder and analysis.md on the current branch, handed to the
        host for evaluation. Nothing is scored before it or changed after it."""
        return await hand_over(lifespan_state(ctx), message.strip() or "candidates", variant)

    @tool(annotations=WRITE, name="commit_round", when=not variant.belief)
    async def commit_round_without_notes(ctx: Context) -> CommitResult:
        """The round's one commit: its candidate folder on the current branch, handed to the host for
        evaluation. Nothing is scored before it or changed after it.

        This run keeps no notes: the commit message is fixed."""
        return await hand_over(lifespan_state(ctx), "candidates", variant)

    @tool(annotations=WAIT)
    async def wait_for_next_round(
        ctx: Context,
        after_round: Annotated[
            int | None,
            Field(
                ge=0, description="Return once a round later than this is published; default the current one."
            ),
        ] = None,
        timeout_seconds: Annotated[
            float, Field(gt=0, le=3600, description="Longest wait, in seconds.")
        ] = 600,
    ) -> WaitResult:
        """Block until a round later than `after_round` is published (or the run ends), or the timeout. After
        commit_round in a session, pass the round you committed; then call get_round."""
        state = lifespan_state(ctx)
        timeout = min(timeout_seconds, state.settings.max_wait_seconds)
        started = time.monotonic()
        latest = _maybe_round(state)
        start_round = after_round if after_round is not None else (latest.round if latest is not None else 0)
        while True:
            advanced = latest is not None and (latest.round > start_round or latest.state == "done")
            remaining = timeout - (time.monotonic() - started)
            if advanced or remaining <= 0:
                return WaitResult(
                    advanced=advanced,
                    waited_seconds=time.monotonic() - started,
                    round=latest.round if latest is not None else None,
                    state=latest.state if latest is not None else None,
                    finished=latest is not None and latest.state == "done",
                )
            await anyio.sleep(min(state.settings.poll_seconds, remaining))
            latest = _maybe_round(state) or latest


async def hand_over(state: RunState, message: str, variant: Variant) -> CommitResult:
    """Commit this round's folder (and analysis.md where the run keeps a belief) and mark the round
    evaluating: the work of `commit_round`."""
    async with state.write_lock:
        round_state = proposing_round(state)
        number = round_state.round

        # Off the event loop (one at a time, under the lock): git costs what the working tree holds.
        def commit() -> tuple[str, str, list[str]]:
            with refusals(), state.repo() as repo:
                return _commit_round(state, round_state, repo, message, variant)

        branch, sha, committed_files = await anyio.to_thread.run_sync(commit)
        state.committed.add(number)
        # The host may have closed the round (its deadline) while this commit was made; never
        # overwrite the round it published since.
        if current_round(state) != round_state:
            raise ToolError(
                f"Round {number} was closed by the host before this commit ({sha[:12]}) was handed over: "
                "the commit stays in the history but is not scored; call get_round for the current round."
            )
        write_round(state.layout, round_state.model_copy(update={"state": "evaluating"}))
    return CommitResult(round=number, commit=sha, branch=branch, files=committed_files, state="evaluating")


def _commit_round(
    state: RunState, round_state: RoundState, repo, message: str, variant: Variant
) -> tuple[str, str, list[str]]:
    """The round's one commit, after checking it is the first: (branch, commit, files)."""
    number = round_state.round
    earlier = next((c for c in repo.lineage().commits if c.subject.startswith(round_subject(number))), None)
    if number in state.committed or earlier is not None:
        where = f" ({earlier.sha[:12]})" if earlier is not None else ""
        raise ToolError(
            f"Round {number} already has its one commit{where}: a round is committed exactly once; "
            "call wait_for_next_round for the next round."
        )
    branch = repo.current_branch()
    folder = guard.resolve_read_path(state.workspace, round_state.candidate_dir)
    if not folder.is_dir() or not any(folder.glob("reward*.py")):
        raise ToolError(
            f"{round_state.candidate_dir}/ holds no candidate: write at least one with "
            "write_candidate before commit_round."
        )
    paths = [round_state.candidate_dir]
    if variant.belief and (state.workspace / guard.ANALYSIS_FILE).is_file():
        paths.append(guard.ANALYSIS_FILE)
    try:
        sha = repo.commit(f"{round_subject(number)} {message}", paths)
    except NothingToCommitError:
        # Without branch rules an agent may have committed the folder itself (with its own shell): the
        # round is then what HEAD holds.
        if variant.branch_discipline or not repo.files_at(repo.head_sha(), round_state.candidate_dir):
            raise
        sha = repo.head_sha()
    return branch, sha, repo.files_changed(sha)


def _maybe_round(state: RunState) -> RoundState | None:
    try:
        return read_round(state.layout)
    except RoundFileError:
        return None
