"""The round and history read tools: the round, rounds, candidates, curves, tracebacks, trajectories. None
of them writes; the workspace's own read tools (files, listings, search, lineage, diffs) are in
`workspace_reads.py`."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Annotated, Any, Literal, TypeVar

import anyio
from mcp.server.mcpserver import Context, MCPServer
from mcp.server.mcpserver.exceptions import ToolError
from mcp_types import ToolAnnotations
from pydantic import Field

from arbo_mcp.server import guard
from arbo_mcp.server.history import HistoryIndex, Row, downsample
from arbo_mcp.server.models import (
    DEFAULT_CANDIDATE_FIELDS,
    CandidateDetail,
    CandidateField,
    CandidatesPage,
    Curves,
    RoundsPage,
    RoundSummary,
    TracebackView,
    TrajectoriesView,
)
from arbo_mcp.server.offer import tool_registrar
from arbo_mcp.server.round_view import RoundView, round_view, view_model
from arbo_mcp.server.state import RunState, lifespan_state
from arbo_mcp.server.trajectories import TrajectoryRequestError, select_trajectories
from arbo_mcp.workspace import FailureKind, Observation, RoundState, WorkspaceError, read_round
from arbo_mcp.workspace.variants import Variant

MAX_PAGE = 500
READ_ONLY = ToolAnnotations(read_only_hint=True, idempotent_hint=True, open_world_hint=False)

Limit = Annotated[int, Field(ge=1, le=500, description="Items per page.")]
Cursor = Annotated[str | None, Field(description="The previous page's next_cursor; omit for the first.")]
CandidateFile = Annotated[
    str,
    Field(description="The candidate's path, e.g. iteration_003/reward2.py."),
]


@contextlib.contextmanager
def refusals() -> Iterator[None]:
    """Turn the guard's and the workspace's refusals into tool errors the agent reads."""
    try:
        yield
    except (guard.GuardError, WorkspaceError) as error:
        raise ToolError(str(error)) from error


T = TypeVar("T")


async def off_the_loop(state: RunState, work: Callable[[], T]) -> T:
    """Run `work` (a tool body whose cost the agent's input sets) in a worker thread, so no call of one
    session delays another's: the event loop only waits. At most `state.SLOW_CALLS` run at once."""
    return await anyio.to_thread.run_sync(work, limiter=state.slow_calls)


def current_round(state: RunState) -> RoundState:
    with refusals():
        return read_round(state.layout)


def page(items: list[Any], limit: int, cursor: str | None) -> tuple[list[Any], dict[str, Any]]:
    """One page of `items` and the page's bookkeeping fields."""
    guard.check_limit(limit, MAX_PAGE)
    start = guard.check_cursor(cursor)
    chunk = items[start : start + limit]
    more = start + limit < len(items)
    return chunk, {
        "total": len(items),
        "truncated": more,
        "next_cursor": guard.make_cursor(start + limit) if more else None,
    }


def candidate_value(row: Row, name: CandidateField) -> Any:
    record, observation = row.record, row.observation
    match name:
        case "round":
            return row.round
        case "failure":
            return row.failure
        case "failure_message":
            return record.error.message if record.error is not None else None
        case "mode" | "decision" | "branch" | "commit":
            return getattr(observation, name)
        case "curves":
            return sorted(record.series)
        case _:
            return getattr(record, name)


def select_candidates(
    history: HistoryIndex,
    *,
    round: int | None,
    min_score: float | None,
    failure: str | None,
    sort: str,
    descending: bool,
) -> list[Row]:
    """The rows that pass the filters, in the asked order (unscored candidates last when sorting by score)."""

    def keep(row: Row) -> bool:
        kind = row.failure
        return (
            (round is None or row.round == round)
            and (min_score is None or (row.score is not None and row.score >= min_score))
            and (
                failure is None
                or (failure == "ok" and kind is None)
                or (failure == "any" and kind is not None)
                or kind == failure
            )
        )

    if sort == "score":
        scored = history.rows_by_score(min_score)
        ordered = scored if descending else scored[::-1]
        picked = ordered if round is None and failure is None else [row for row in ordered if keep(row)]
        if min_score is None:
            picked = picked + [row for row in history.rows() if row.score is None and keep(row)]
        return picked
    rows = history.rows()
    return [row for row in (reversed(rows) if descending else rows) if keep(row)]


def summarise(o: Observation) -> RoundSummary:
    """A round's line without its candidates' records."""
    scored = [c for c in o.raw.candidates if c.fully_trained]
    return RoundSummary(
        round=o.round,
        mode=o.mode,
        decision=o.decision,
        best_score=o.reward,
        commit=o.commit,
        branch=o.branch,
        parent=o.parent,
        samples_used=o.samples_used,
        attempts_used=o.attempts_used,
        candidates=len(o.raw.candidates),
        failed=sum(1 for c in o.raw.candidates if not c.ok),
        stopped=sum(1 for c in o.raw.candidates if c.stopped_at is not None),
        best_file=max(scored, key=lambda c: c.score).file if scored else None,
        events=list(o.events),
    )


def find_candidate(state: RunState, file: str) -> Row:
    row = state.history.candidate(file)
    if row is None:
        raise ToolError(
            f"No recorded candidate is named {file[:80]!r}: give a path from list_candidates, such as "
            "'iteration_001/reward1.py'."
        )
    return row


def withheld(variant: Variant) -> dict[str, str]:
    """The workspace folders the read tools refuse under `variant`, each with its refusal."""
    if variant.history_tools:
        return {}
    if variant.retriever is not None:
        why = (
            f"'.arbo_history/' is not served in this run (history {variant.history}): past observations "
            "come only through retrieve_history."
        )
    elif not variant.results_shown:
        why = "This run shows nothing of earlier rounds (history none): there is no observation log to read."
    else:
        why = (
            f"This run keeps no observation log (history {variant.history}): get_round carries the "
            "incumbent and, in last_round, the previous round's observation line."
        )
    return {".arbo_history": why}


def register(server: MCPServer, variant: Variant) -> None:
    """Add the read tools `variant` serves to `server`."""
    tool = tool_registrar(server, variant)

    async def get_round(ctx: Context) -> RoundView:
        """The current round: mode, steering prompt, state, budget used (before this round) and left (this one
        included), incumbent, training progress while evaluating, `finished` at the end. Start every round
        here.

        Under the histories that serve the observation log, `last_round` summarises the last recorded round;
        under `no-observations` it is that round's whole observation line, its curves cut to a few points; the
        retrieval histories have no `last_round`; under `none` there is neither `last_round` nor incumbent
        nor progress."""
        state = lifespan_state(ctx)
        return round_view(current_round(state), variant, state.history)

    # The answer's model (and so its schema) depends on the variant: see round_view.py.
    get_round.__annotations__["return"] = view_model(variant)
    tool(annotations=READ_ONLY)(get_round)

    @tool(annotations=READ_ONLY)
    async def list_rounds(ctx: Context, limit: Limit = 50, cursor: Cursor = None) -> RoundsPage:
        """One summary per past round, oldest first: mode, decision, best score and file, commit, branch,
        budget counts, failures, host events. Paginated."""
        with refusals():
            chunk, meta = page(lifespan_state(ctx).history.observations(), limit, cursor)
        return RoundsPage(rounds=[summarise(o) for o in chunk], **meta)

    @tool(annotations=READ_ONLY)
    async def list_candidates(
        ctx: Context,
        round: Annotated[int | None, Field(ge=1, description="Only this round's candidates.")] = None,
        min_score: Annotated[
            float | None, Field(description="Only candidates scoring at least this.")
        ] = None,
        failure: Annotated[
            FailureKind | Literal["ok", "any"] | None,
            Field(description="'ok' (scored), 'any' (failed), or one failure kind such as 'exception'."),
        ] = None,
        sort: Annotated[
            Literal["score", "round"], Field(description="Order by score or by round.")
        ] = "score",
        descending: Annotated[bool, Field(description="Highest score / latest round first.")] = True,
        fields: Annotated[
            list[CandidateField] | None,
            Field(description="Columns to return; default round, file, score, failure, stopped_at."),
        ] = None,
        limit: Limit = 50,
        cursor: Cursor = None,
    ) -> CandidatesPage:
        """Candidates across rounds, filtered (round, min_score, failure) and sorted (score or round), with
        only the `fields` asked for. Paginated.

        Metrics and curve names are large: ask for them when needed. Unscored candidates come last when
        sorting by score. A candidate with a `stopped_at` was ended early by the run's stopping rule: its
        score is of a partial training (stop_reason says why) and it is never the incumbent."""
        chosen = list(dict.fromkeys(fields or DEFAULT_CANDIDATE_FIELDS))
        history = lifespan_state(ctx).history
        with refusals():
            if round is not None:
                guard.check_round_id(round, len(history.observations()))
            rows = select_candidates(
                history,
                round=round,
                min_score=min_score,
                failure=failure,
                sort=sort,
                descending=descending,
            )
            chunk, meta = page(rows, limit, cursor)
        return CandidatesPage(
            fields=chosen,
            candidates=[{name: candidate_value(row, name) for name in chosen} for row in chunk],
            **meta,
        )

    @tool(annotations=READ_ONLY)
    async def get_candidate(ctx: Context, file: CandidateFile) -> CandidateDetail:
        """One candidate's committed code and record: score, failure, metrics, curve names and point counts,
        training log tail. Curves come from get_curves."""
        state = lifespan_state(ctx)
        row = find_candidate(state, file)
        record, observation = row.record, row.observation
        code = None
        if observation.commit is not None:
            with contextlib.suppress(WorkspaceError), state.repo() as repo:
                code = repo.read_file_at(observation.commit, record.file)
        return CandidateDetail(
            round=row.round,
            file=record.file,
            mode=observation.mode,
            decision=observation.decision,
            commit=observation.commit,
            branch=observation.branch,
            score=record.score,
            failure=row.failure,
            failure_message=record.error.message if record.error is not None else None,
            duplicate=record.duplicate,
            metrics=record.metrics,
            curves={name: len(series.values) for name, series in sorted(record.series.items())},
            train_log=record.train_log,
            code_sha=record.code_sha,
            seconds=record.seconds,
            timesteps=record.timesteps,
            trained=record.trained,
            cpu_seconds=record.cpu_seconds,
            stopped_at=record.stopped_at,
            stop_rule=record.stop_rule,
            stop_reason=record.stop_reason,
            code=code,
        )

    @tool(annotations=READ_ONLY)
    async def get_curves(
        ctx: Context,
        file: CandidateFile,
        names: Annotated[
            list[str] | None,
            Field(description="Curve names, e.g. gpt_reward, rew_distance, the metric; default all."),
        ] = None,
        max_points: Annotated[int, Field(ge=2, le=10_000, description="Most points per curve.")] = 100,
    ) -> Curves:
        """A candidate's training curves (gpt_reward, rew_<term>, the metric per checkpoint), each downsampled
        to max_points, both ends kept."""
        with refusals():
            guard.check_max_points(max_points)
        record = find_candidate(lifespan_state(ctx), file).record
        names = list(dict.fromkeys(names)) if names else sorted(record.series)
        unknown = [name for name in names if name not in record.series]
        if unknown:
            raise ToolError(
                f"{record.file} has no curve {unknown[0][:60]!r}; its curves are: {', '.join(sorted(record.series))}."
            )
        curves = {name: downsample(record.series[name], max_points) for name in names}
        return Curves(
            file=record.file,
            available=sorted(record.series),
            curves=curves,
            downsampled=any(len(record.series[n].values) > max_points for n in names),
        )

    @tool(annotations=READ_ONLY)
    async def get_traceback(ctx: Context, file: CandidateFile) -> TracebackView:
        """Why a candidate failed: the named failure, its message, its own traceback, the training log tail.

        Fix a crash before judging the idea behind it."""
        record = find_candidate(lifespan_state(ctx), file).record
        error = record.error
        return TracebackView(
            file=record.file,
            failed=error is not None,
            failure=error.kind if error else None,
            failure_message=error.message if error else "",
            traceback=error.traceback if error else "",
            train_log=record.train_log,
        )

    @tool(annotations=READ_ONLY)
    async def get_trajectories(
        ctx: Context,
        file: CandidateFile,
        episodes: Annotated[int, Field(ge=1, le=20, description="How many recorded episodes.")] = 2,
        fields: Annotated[
            list[str] | None,
            Field(description="State fields as named in env.py, and/or 'action'; default all."),
        ] = None,
        max_steps: Annotated[int, Field(ge=2, le=10_000, description="Most steps per episode.")] = 200,
    ) -> TrajectoriesView:
        """A trained candidate's policy step by step: the named state and action of a few
        training-distribution episodes of its best checkpoint, downsampled to max_steps.

        Never the held-out evaluation episodes. Compare two candidates on the same seed to see where their
        behaviours part."""
        with refusals():
            guard.check_max_points(max_steps)
        record = find_candidate(lifespan_state(ctx), file).record
        if record.trajectories is None or not record.trajectories.episodes:
            why = (
                "it has no score"
                if not record.ok
                else "its task records none (a task scored on its training episodes, such as traffic)"
            )
            raise ToolError(
                f"{record.file} has no recorded trajectories: {why}. Use get_curves for its training curves."
            )
        try:
            return select_trajectories(
                record.file, record.trajectories, episodes=episodes, fields=fields, max_steps=max_steps
            )
        except TrajectoryRequestError as error:
            raise ToolError(str(error)) from None
