"""The workspace's read tools: files, listings, searches, the search tree and diffs. None of them writes.

Every path an agent gives passes the guard; the costly ones (reads, listings, diffs) run off the event
loop and searches in the search pool's worker processes, so no call of one session holds another.
"""

from __future__ import annotations

import re
from typing import Annotated, Any

from mcp.server.mcpserver import Context, MCPServer
from pydantic import Field

from arbo_mcp.server import files, guard
from arbo_mcp.server.history import Row
from arbo_mcp.server.models import (
    DiffView,
    FileList,
    FileSlice,
    LineageCandidate,
    LineageCommit,
    LineageView,
    ListedFile,
    SearchMatch,
    SearchResult,
)
from arbo_mcp.server.offer import tool_registrar
from arbo_mcp.server.reads import READ_ONLY, Cursor, Limit, off_the_loop, page, refusals, withheld
from arbo_mcp.server.state import lifespan_state, session_key
from arbo_mcp.workspace.variants import Variant

_LINEAGE_WITHOUT_SCORES = (
    "The search tree: branches and their heads; every commit (oldest first) with its parents, the branches "
    "it heads and the round its subject names. This run's history shows no scores: `candidates` is "
    "always empty. Paginated."
)
_ROUND_SUBJECT = re.compile(r"Round ([1-9][0-9]{0,5}):")


def register(server: MCPServer, variant: Variant) -> None:
    """Add the workspace's read tools to `server`."""
    tool = tool_registrar(server, variant)
    hidden = withheld(variant)

    @tool(annotations=READ_ONLY)
    async def read_file(
        ctx: Context,
        path: Annotated[
            str, Field(description="Workspace-relative path, e.g. env.py or iteration_002/reward1.py.")
        ],
        start_line: Annotated[int, Field(ge=1, description="First line to return (1-based).")] = 1,
        end_line: Annotated[
            int | None, Field(ge=1, description="Last line (inclusive); default the end.")
        ] = None,
    ) -> FileSlice:
        """A workspace text file, whole or a line range: at most 2,000 lines or 256 KB a call (`truncated`
        says to ask again from end_line + 1). Start with env.py.

        A single line over 256 KB comes back cut, and `line_cut` says so."""
        state = lifespan_state(ctx)

        def read() -> tuple[Any, files.Slice]:
            with refusals():
                start, end = guard.check_line_range(start_line, end_line)
                target = guard.resolve_read_path(state.workspace, path, hidden)
                return target, files.read_lines(target, start, end)

        target, part = await off_the_loop(state, read)
        return FileSlice(
            path=target.relative_to(state.workspace.resolve()).as_posix(),
            start_line=part.start,
            end_line=part.end,
            total_lines=part.total,
            text=part.text,
            truncated=part.truncated,
            line_cut=part.line_cut,
        )

    @tool(annotations=READ_ONLY)
    async def search_files(
        ctx: Context,
        pattern: Annotated[str, Field(description="A Python regular expression, e.g. 'def compute_reward'.")],
        under: Annotated[str, Field(description="Folder or file to search, workspace-relative.")] = ".",
        ignore_case: bool = False,
        limit: Limit = 100,
        cursor: Cursor = None,
    ) -> SearchResult:
        """Lines matching a Python regex in the workspace's text files. Paginated; a search past 3 s is
        refused: make the pattern more specific.

        .git is excluded and symbolic links are not followed; at most 16 MB are scanned and 10,000 matches
        kept per call."""
        state = lifespan_state(ctx)

        with refusals():
            compiled = guard.check_regex(pattern, ignore_case=ignore_case)
            target = guard.resolve_read_path(state.workspace, under, hidden)
            if not target.exists():
                raise guard.GuardError(
                    f"search_files searches a folder or file that exists; {under[:60]!r} does not."
                )
            scan = await state.searches.search(
                state.workspace.resolve(), target, compiled, frozenset(hidden), owner=session_key(ctx)
            )
        with refusals():
            chunk, meta = page(scan.hits, limit, cursor)
        return SearchResult(
            matches=[SearchMatch(path=h.path, line=h.line, text=h.text) for h in chunk],
            files_scanned=scan.scanned,
            files_skipped=scan.skipped,
            scan_capped=scan.capped,
            **meta,
        )

    @tool(annotations=READ_ONLY, description=None if variant.history_tools else _LINEAGE_WITHOUT_SCORES)
    async def get_lineage(ctx: Context, limit: Limit = 200, cursor: Cursor = None) -> LineageView:
        """The search tree: branches and their heads; every commit (oldest first) with its parents, the
        branches it heads, its round and the scores of the candidates trained from it. Paginated."""
        state = lifespan_state(ctx)
        with refusals(), state.repo() as repo:
            lineage = repo.lineage()
        # Scores are observations: the restricted histories show the tree without them.
        by_commit = state.history.by_commit() if variant.history_tools else {}
        heads: dict[str, list[str]] = {}
        for branch in lineage.branches:
            heads.setdefault(branch.head, []).append(branch.name)
        commits = [
            LineageCommit(
                commit=c.sha,
                parents=c.parents,
                subject=c.subject,
                heads=heads.get(c.sha, []),
                files=c.files,
                round=_lineage_round(c.subject, by_commit.get(c.sha), variant),
                candidates=[
                    LineageCandidate(round=r.round, file=r.record.file, score=r.record.score)
                    for r in by_commit.get(c.sha, [])
                ],
            )
            for c in lineage.commits
        ]
        with refusals():
            chunk, meta = page(commits, limit, cursor)
        return LineageView(
            bootstrap_sha=lineage.bootstrap_sha,
            current_branch=lineage.current_branch,
            branches={b.name: b.head for b in lineage.branches},
            commits=chunk,
            **meta,
        )

    @tool(annotations=READ_ONLY)
    async def list_files(
        ctx: Context,
        under: Annotated[str, Field(description="Folder (or file) to list, workspace-relative.")] = ".",
        pattern: Annotated[
            str | None,
            Field(
                description="Shell glob: on the path if it holds '/' (iteration_*/*.py), else on the name."
            ),
        ] = None,
        limit: Limit = 200,
        cursor: Cursor = None,
    ) -> FileList:
        """The workspace's files below `under` with their sizes, committed or not, optionally filtered by a
        glob. Paginated.

        Sorted by path; .git, host/ and symbolic links are left out, and at most 20,000 entries are walked."""
        state = lifespan_state(ctx)

        def walk() -> files.Listing:
            with refusals():
                glob = guard.check_glob(pattern)
                target = guard.resolve_list_root(state.workspace, under, hidden)
                return files.list_workspace(state.workspace.resolve(), target, glob, frozenset(hidden))

        listing = await off_the_loop(state, walk)
        with refusals():
            chunk, meta = page(listing.files, limit, cursor)
        return FileList(
            files=[ListedFile(path=path, bytes=size) for path, size in chunk],
            links_skipped=listing.links,
            walk_capped=listing.capped,
            **meta,
        )

    @tool(annotations=READ_ONLY)
    async def diff(
        ctx: Context,
        base: Annotated[
            str, Field(description="HEAD, main, explore/<name> or a commit hash; default HEAD.")
        ] = "HEAD",
        head: Annotated[
            str | None, Field(description="Another version; omit to compare with the working tree.")
        ] = None,
        path: Annotated[str | None, Field(description="Limit the diff to this workspace path.")] = None,
    ) -> DiffView:
        """A unified diff between two versions, or between one and the working tree (new files included):
        diff() alone shows this round's uncommitted work against HEAD.

        Versions are HEAD, main, explore/<name> or a commit hash; `path` limits it to one path. Cut at 200 KB;
        refused past 5 s."""
        state = lifespan_state(ctx)
        with refusals():
            free = not variant.branch_discipline
            base = guard.check_revision(base, any_branch=free)
            head = guard.check_revision(head, any_branch=free) if head is not None else None
            if path is not None:
                resolved = guard.resolve_read_path(state.workspace, path, hidden)
                path = resolved.relative_to(state.workspace.resolve()).as_posix()

        def compare() -> tuple[str, list[str], bool]:
            with refusals():
                return files.git_diff(state.workspace, base, head, path, exclude=tuple(hidden))

        text, changed, truncated = await off_the_loop(state, compare)
        return DiffView(base=base, head=head or "working tree", files=changed, diff=text, truncated=truncated)


def _lineage_round(subject: str, rows: list[Row] | None, variant: Variant) -> int | None:
    """The round of a commit: the host's record where the history tools are served, else the round a
    commit_round commit names in its subject (`Round 3: ...`)."""
    if variant.history_tools:
        return rows[0].round if rows else None
    found = _ROUND_SUBJECT.match(subject)
    return int(found[1]) if found else None
