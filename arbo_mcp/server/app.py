"""`build_server`: the agent-facing MCP server of one run, with its tools, resources and prompt."""

from __future__ import annotations

import contextlib
import json
import re
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import mcp_types
from mcp.server.context import ServerRequestContext
from mcp.server.mcpserver import MCPServer
from mcp.server.mcpserver.exceptions import ResourceError, ResourceNotFoundError
from mcp.server.subscriptions import InMemorySubscriptionBus
from mcp.shared.exceptions import MCPError

from arbo_mcp.server import reads, retrieval_tool, workspace_reads, writes
from arbo_mcp.server.answer_cap import AnswerCap
from arbo_mcp.server.arguments import CallCheck
from arbo_mcp.server.history import HistoryIndex
from arbo_mcp.server.round_view import round_view
from arbo_mcp.server.schemas import compact_tools
from arbo_mcp.server.state import OBSERVATIONS_URI, ROUND_URI, RunState, ServerSettings, run_state
from arbo_mcp.workspace import RunLayout, WorkspaceError, WorkspaceRepo, read_round, read_task_facts
from arbo_mcp.workspace.prompts import INSTRUCTION_DESCRIPTION, INSTRUCTION_NAME, render_published_round
from arbo_mcp.workspace.variants import Variant, read_variant

__all__ = ["OBSERVATIONS_URI", "ROUND_URI", "TOOLS", "ServerSettings", "build_server", "resources_of"]

TOOLS = Variant().tools
"""The tool names of the full method: the contract with every agent. `Variant.tools` gives each
ablation's."""

CANDIDATE_TEMPLATES = frozenset(
    f"arbo://candidates/{{round}}/{{file}}/{part}" for part in ("code", "curves", "traceback")
)


def resources_of(variant: Variant) -> tuple[frozenset[str], frozenset[str]]:
    """The resource URIs and resource templates the server serves under `variant`."""
    if variant.history_tools:
        return frozenset({ROUND_URI, "arbo://task", OBSERVATIONS_URI}), CANDIDATE_TEMPLATES
    return frozenset({ROUND_URI, "arbo://task"}), frozenset()


def instructions(variant: Variant) -> str:
    """The server's `instructions`: what to call, in order, with the tools this variant serves."""
    if variant.history_tools:
        history = "the history with list_rounds, list_candidates, get_curves and get_traceback, "
    elif variant.retriever is not None:
        history = "past observations with retrieve_history, "
    elif not variant.results_shown:
        history = ""  # history none: nothing of an earlier round is served
    else:
        history = "the incumbent and the last round's results in get_round, "
    writes = "write_candidate, write_analysis" if variant.belief else "write_candidate"
    order = (
        f"then checkout, {writes} and commit_round once"
        if variant.branch_discipline
        else f"then {writes} and commit_round, on any branch, round after round (wait_for_next_round "
        "between rounds)"
    )
    return (
        "arbo-mcp serves one reward-design search. Read the round with get_round (or the prompt "
        f"reward_design), {history}the files with read_file and search_files; {order}. Subscribe to "
        "arbo://round/current to learn when the next round starts."
    )


INSTRUCTIONS = instructions(Variant())

SUBSCRIBABLE = frozenset({ROUND_URI, OBSERVATIONS_URI})

_ACCEPTANCE_KEY = re.compile(r"steered by `([^`]+)`")


def build_server(settings: ServerSettings | Path | str) -> MCPServer[RunState]:
    """The MCP server for the run directory in `settings`; nothing else is read until a client asks.

    Given a bare path, the server serves the variant the run's run.toml records (the full method if
    there is none); `ServerSettings` says it outright.
    """
    if not isinstance(settings, ServerSettings):
        root = Path(settings)
        settings = ServerSettings(run=root, variant=read_variant(RunLayout(root).run_toml) or Variant())
    layout = RunLayout(settings.run)
    # The task's facts shape the surface (the tools a task can answer, the state fields candidates may
    # read); without the file (a run made before it existed) the server checks less and offers all.
    facts = read_task_facts(layout.task_facts)
    variant = settings.variant if facts is None else settings.variant.for_task(facts.records_trajectories)
    bus = InMemorySubscriptionBus()
    history = HistoryIndex(layout.mirror)

    @contextlib.asynccontextmanager
    async def lifespan(_: MCPServer[RunState]) -> AsyncIterator[RunState]:
        async with run_state(settings, bus, history) as state:
            yield state

    server: MCPServer[RunState] = MCPServer(
        "arbo-mcp",
        title="arbo-mcp: reward design workspace",
        instructions=instructions(variant),
        lifespan=lifespan,
        subscriptions=bus,
        log_level="WARNING",
    )
    reads.register(server, variant)
    workspace_reads.register(server, variant)
    writes.register(server, variant, facts.state_fields if facts is not None else None)
    retrieval_tool.register(server, variant, retrieval_tool.Retriever(history))
    compact_tools(server)
    server.middleware.append(CallCheck(server))
    server.middleware.append(AnswerCap())
    _register_resources(server, layout, history, variant)
    _register_prompt(server, layout, variant)
    _register_legacy_subscriptions(server, variant)
    return server


def _read_text(path: Path, what: str) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ResourceNotFoundError(f"{what} does not exist yet in this run.") from None


def _register_resources(
    server: MCPServer[RunState], layout: RunLayout, history: HistoryIndex, variant: Variant
) -> None:
    @server.resource(ROUND_URI, name="current_round", mime_type="application/json")
    def round_current() -> str:
        """What get_round answers: the round, its state, the budget used and left, the incumbent, the
        training progress. Subscribe to hear when it changes."""
        try:
            return round_view(read_round(layout), variant, history).model_dump_json()
        except WorkspaceError as error:
            raise ResourceNotFoundError(str(error)) from None

    @server.resource("arbo://task", name="task", mime_type="text/markdown")
    def task() -> str:
        """TASK.md: the task's description, reward contract, acceptance metric and budget."""
        return _read_text(layout.task_md, "TASK.md")

    if not variant.history_tools:
        return  # the observations and the candidates' records are what the restricted histories withhold

    @server.resource(OBSERVATIONS_URI, name="observations", mime_type="application/jsonl")
    def observations() -> str:
        """Every past round as one JSON line (the read-only mirror .arbo_history/observations.jsonl)."""
        return layout.mirror.read_text(encoding="utf-8") if layout.mirror.exists() else ""

    def candidate(round: str, file: str) -> Any:
        row = history.candidate(f"{RunLayout.iteration_name(_round_number(round))}/{file}")
        if row is None:
            raise ResourceNotFoundError(
                f"No recorded candidate {file!r} in round {round}: see list_candidates."
            )
        return row

    @server.resource(
        "arbo://candidates/{round}/{file}/code", name="candidate_code", mime_type="text/x-python"
    )
    def candidate_code(round: str, file: str) -> str:
        """A candidate's code as committed, e.g. arbo://candidates/3/reward2.py/code."""
        row = candidate(round, file)
        if row.observation.commit is None:
            raise ResourceNotFoundError("This candidate's round has no commit.")
        try:
            with WorkspaceRepo(layout) as repo:
                return repo.read_file_at(row.observation.commit, row.record.file)
        except WorkspaceError as error:
            raise ResourceError(str(error)) from None

    @server.resource(
        "arbo://candidates/{round}/{file}/curves", name="candidate_curves", mime_type="application/json"
    )
    def candidate_curves(round: str, file: str) -> str:
        """A candidate's full training curves, undownsampled, as JSON {term: {timesteps, values}}."""
        record = candidate(round, file).record
        return json.dumps({name: s.model_dump(mode="json") for name, s in record.series.items()})

    @server.resource(
        "arbo://candidates/{round}/{file}/traceback", name="candidate_traceback", mime_type="text/plain"
    )
    def candidate_traceback(round: str, file: str) -> str:
        """A candidate's named failure, its message and its traceback (empty if it trained)."""
        error = candidate(round, file).record.error
        return "" if error is None else f"{error.kind}: {error.message}\n\n{error.traceback}"


def _round_number(text: str) -> int:
    if not text.isdigit() or not 1 <= int(text) <= 99_999:
        raise ResourceNotFoundError(f"Rounds are whole numbers from 1; got {text[:20]!r}.")
    return int(text)


def _register_prompt(server: MCPServer[RunState], layout: RunLayout, variant: Variant) -> None:
    @server.prompt(name=INSTRUCTION_NAME, description=INSTRUCTION_DESCRIPTION)
    def reward_design() -> str:
        """The instruction for the current round, with the task prompt and the round's steering prompt."""
        # An MCPError reaches the client with its message; anything else raised here would reach it as
        # "Internal server error".
        try:
            round_state = read_round(layout)
            task_prompt = layout.task_md.read_text(encoding="utf-8")
        except (WorkspaceError, OSError) as error:
            raise MCPError(
                code=mcp_types.INTERNAL_ERROR,
                message=f"The round prompt cannot be rendered yet ({error}): the host publishes it when a "
                "round starts; call get_round, or subscribe to arbo://round/current and ask again.",
            ) from None
        found = _ACCEPTANCE_KEY.search(task_prompt)
        acceptance_key = found[1] if found else "the acceptance metric"
        return render_published_round(round_state, task_prompt, acceptance_key, variant)


def _register_legacy_subscriptions(server: MCPServer[RunState], variant: Variant) -> None:
    subscribable = resources_of(variant)[0] & SUBSCRIBABLE

    # MCPServer serves the 2026 `subscriptions/listen` itself; the 2025 pair is ours to serve, and the
    # SDK offers no MCPServer-level hook for a spec method, so it goes on the low-level server.
    async def subscribe(
        ctx: ServerRequestContext[RunState], params: mcp_types.SubscribeRequestParams
    ) -> mcp_types.EmptyResult:
        if params.uri not in subscribable:
            raise _invalid(params.uri, subscribable)
        ctx.lifespan_context.subscribe(ctx.session, params.uri)
        return mcp_types.EmptyResult()

    async def unsubscribe(
        ctx: ServerRequestContext[RunState], params: mcp_types.UnsubscribeRequestParams
    ) -> mcp_types.EmptyResult:
        ctx.lifespan_context.unsubscribe(ctx.session, params.uri)
        return mcp_types.EmptyResult()

    lowlevel = server._lowlevel_server
    lowlevel.add_request_handler("resources/subscribe", mcp_types.SubscribeRequestParams, subscribe)
    lowlevel.add_request_handler("resources/unsubscribe", mcp_types.UnsubscribeRequestParams, unsubscribe)


def _invalid(uri: str, subscribable: frozenset[str]) -> MCPError:
    return MCPError(
        code=mcp_types.INVALID_PARAMS,
        message=f"Subscriptions are offered for {', '.join(sorted(subscribable))}; not for {uri[:80]!r}.",
    )
