"""One round of the scripted proposer over MCP: read the round and history, pick the branch and base
program the mode asks for, write the search's candidates and the analysis, commit once.

It reads the server's tool list first and uses what is served, so it runs under every ablation: the
history from list_candidates and get_candidate, or from retrieve_history, or only the round's incumbent
and last round (no-observations), or nothing at all (`--history none`: every round then varies the
seed program afresh, an independent draw); analysis.md only where write_analysis is served; and under
the schedule `none` (mode `none`, no branch rules) it stays on its branch and refines the best so far.
"""

from __future__ import annotations

import string
from dataclasses import dataclass
from typing import Any

from mcp import Client

from clients.scripted.errors import NothingToPropose, ToolRefused
from clients.scripted.program import ProgramError
from clients.scripted.search import BROAD, NARROW, Breadth, Candidate, propose, round_rng
from clients.scripted.seed import SeedProgram, find_seed_program
from clients.scripted.tools import Served, call, pages, read_whole_file, served_tools


@dataclass(frozen=True)
class Options:
    """What the host tells the proposer besides the run."""

    seed: int = 0
    """The run's seed; with the round number it fixes every random choice."""
    seed_program: SeedProgram | None = None
    """The task's reference reward, if the host hands it over rather than the workspace showing it."""
    explore: Breadth = BROAD
    """How far an explore round's candidates move from their base."""
    exploit: Breadth = NARROW
    """How far an exploit round's candidates move from the incumbent."""


@dataclass(frozen=True)
class Outcome:
    """The round's one commit."""

    round: int
    mode: str
    branch: str
    commit: str
    files: list[str]


@dataclass(frozen=True)
class _Plan:
    branch: str
    base: str
    base_label: str
    breadth: Breadth
    notes: list[str]


async def propose_round(client: Client, options: Options, served: Served | None = None) -> Outcome:
    """Propose, write and commit the current round; raises a ProposerError if it cannot."""
    served = served or await served_tools(client)
    current = await call(client, "get_round")
    number, mode = current["round"], current["mode"]
    if current["state"] != "proposing":
        raise NothingToPropose(f"round {number} is {current['state']}, not proposing: nothing to write")
    size = min(current["n_max"], current["samples_max"] - current["samples_used"])
    if size < 1:
        raise NothingToPropose(f"round {number}: the sample budget is spent")
    if mode == "explore":
        plan = await _explore(client, number, options, served)
    elif mode == "exploit":
        plan = await _exploit(client, current, options, served)
    else:
        plan = await _unsteered(client, current, options, served)
    avoid = await _tried(client, current, plan.base, served)
    rng = round_rng(options.seed, number)
    try:
        candidates = propose(plan.base, size, rng, plan.breadth, avoid)
    except ProgramError as error:
        raise NothingToPropose(f"round {number}: {plan.base_label} cannot be varied: {error}") from None
    if not candidates:
        raise NothingToPropose(f"round {number}: every variation of {plan.base_label} was tried already")
    for index, candidate in enumerate(candidates, start=1):
        await call(client, "write_candidate", index=index, code=candidate.code)
    if "write_analysis" in served.names:
        await call(client, "write_analysis", text=analysis(number, mode, plan, candidates, options.seed))
    what = "probe" if mode == "explore" else "refinement"
    message = f"scripted {mode}: {len(candidates)} {what}s of {plan.base_label}"[:500]
    if served.takes("commit_round", "message"):
        done = await call(client, "commit_round", message=message)
    else:
        done = await call(client, "commit_round")
    return Outcome(number, mode, done["branch"], done["commit"], done["files"])


async def _tried(client: Client, current: dict[str, Any], base: str, served: Served) -> frozenset[str]:
    """The code hashes the history shows as tried, through whichever tools are served."""
    if "list_candidates" in served.names:
        rows = await pages(
            client, "list_candidates", "candidates", fields=["code_sha"], sort="round", limit=500
        )
    elif "retrieve_history" in served.names:
        rows = (await call(client, "retrieve_history", query=base, k=20))["observations"]
    else:
        last = current.get("last_round") or {}
        rows = last.get("raw", {}).get("candidates", [])
    return frozenset(row["code_sha"] for row in rows if row.get("code_sha"))


def analysis(number: int, mode: str, plan: _Plan, candidates: list[Candidate], seed: int) -> str:
    """analysis.md: the base, the search, then one hypothesis line per candidate."""
    lines = [
        f"# Round {number} ({mode}): scripted proposer",
        "",
        f"Base program: {plan.base_label}, on `{plan.branch}`.",
        *plan.notes,
        f"Search: constants scaled by log-normal factors (sigma {plan.breadth.sigma}), each term switched "
        f"on or off with chance {plan.breadth.switch_chance}; seed {seed}, round {number}.",
        "",
    ]
    for index, candidate in enumerate(candidates, start=1):
        changed = ", ".join(candidate.changes)
        lines.append(f"reward{index}.py: {changed}. Hypothesis: {candidate.hypothesis}.")
    return "\n".join(lines) + "\n"


async def _explore(client: Client, number: int, options: Options, served: Served) -> _Plan:
    seed = await find_seed_program(client, options.seed_program, served)
    branches = (await call(client, "get_lineage", limit=1))["branches"]
    name = next(
        f"explore/r{number:03d}-{letter}"
        for letter in string.ascii_lowercase
        if f"explore/r{number:03d}-{letter}" not in branches
    )
    await call(client, "checkout", branch=name)
    return _Plan(name, seed.code, seed.origin, options.explore, [])


async def _exploit(client: Client, current: dict[str, Any], options: Options, served: Served) -> _Plan:
    await call(client, "checkout", branch="main")
    incumbent = current.get("incumbent")
    notes: list[str] = []
    if incumbent is not None:
        detail = (
            await call(client, "get_candidate", file=incumbent["file"])
            if "get_candidate" in served.names
            else {}
        )
        merged, refused = await _merge_probe(client, incumbent["commit"], detail.get("branch"))
        if merged:
            notes.append(f"Merged `{merged}` into `main`: it holds the incumbent.")
        if refused:
            notes.append(f"Could not merge the incumbent's branch ({refused}); refining it on `main` as is.")
        code = detail.get("code") if detail else await _working_copy(client, incumbent["file"])
        if code:
            label = f"the incumbent {incumbent['file']} (score {incumbent['score']:.6g})"
            return _Plan("main", code, label, options.exploit, notes)
        notes.append(f"The incumbent {incumbent['file']} has no committed code; starting from the seed.")
    seed = await find_seed_program(client, options.seed_program, served)
    return _Plan("main", seed.code, seed.origin, options.exploit, notes)


async def _unsteered(client: Client, current: dict[str, Any], options: Options, served: Served) -> _Plan:
    """No steering, no branch rules (the schedule `none`): a plain hill climb on the branch it is on,
    from the seed until something scores, then from the best so far."""
    branch = (await call(client, "get_lineage", limit=1))["current_branch"] or "main"
    incumbent = current.get("incumbent")
    if incumbent is not None:
        code = await _working_copy(client, incumbent["file"])
        if code:
            label = f"the best so far {incumbent['file']} (score {incumbent['score']:.6g})"
            return _Plan(branch, code, label, options.exploit, [])
    seed = await find_seed_program(client, options.seed_program, served)
    return _Plan(branch, seed.code, seed.origin, options.explore, [])


async def _working_copy(client: Client, path: str) -> str | None:
    """A file as the checked-out branch holds it, or None if it does not."""
    try:
        return await read_whole_file(client, path)
    except ToolRefused:
        return None


async def _merge_probe(client: Client, commit: str, branch: str | None) -> tuple[str | None, str | None]:
    """Fold the incumbent's explore branch into main if main does not contain it yet: (merged, refusal)."""
    lineage = await call(client, "get_lineage", limit=500)
    commits = await pages(client, "get_lineage", "commits", limit=500)
    parents = {c["commit"]: c["parents"] for c in commits}
    if commit in _ancestors(lineage["branches"]["main"], parents):
        return None, None
    candidates = [branch] if branch else []
    candidates += sorted(b for b in lineage["branches"] if b.startswith("explore/"))
    for name in dict.fromkeys(candidates):
        if name in lineage["branches"] and commit in _ancestors(lineage["branches"][name], parents):
            try:
                await call(client, "merge", branch=name)
            except ToolRefused as refusal:
                return None, str(refusal)
            return name, None
    return None, None


def _ancestors(head: str, parents: dict[str, list[str]]) -> set[str]:
    seen, todo = set(), [head]
    while todo:
        sha = todo.pop()
        if sha not in seen:
            seen.add(sha)
            todo.extend(parents.get(sha, []))
    return seen
