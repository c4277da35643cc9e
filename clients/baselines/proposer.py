"""One round of a baseline: read what the host trained of the method's last batch, let the method
select and expand, write and commit the new batch, and keep the method's state for the next round.

The order makes a crash at any point safe. The results of the last batch are taken in and saved before
anything new is asked of the model, so they are never taken in twice. The new batch is saved, as
`pending`, before `commit_round`: if the run dies between the two, the next run for the same round
writes the same files again and commits them, with no new calls; if it dies after the commit, the next
round's run reads that batch's results like any other.
"""

from __future__ import annotations

import random
from dataclasses import dataclass

from mcp import Client

from clients.baselines.base import Context, Method
from clients.baselines.eureka import Eureka
from clients.baselines.llm import LLM, Log
from clients.baselines.revolve import REvolve
from clients.baselines.rf_agent import RFAgent
from clients.baselines.rstar import RStar
from clients.baselines.session import RunSession, missing_tools
from clients.baselines.settings import MethodSettings
from clients.baselines.shinka import Shinka
from clients.baselines.store import BaselineState, LedgerEntry, Pending, StateStore
from clients.baselines.usage import Role, RoleUsage, Stop, Usage

__all__ = ["CLASSES", "play_round"]

CLASSES: dict[str, type[Method]] = {m.name: m for m in (Eureka, REvolve, RFAgent, RStar, Shinka)}


@dataclass(frozen=True)
class Options:
    """What the host tells a baseline besides its method and settings."""

    seed: int = 0
    """The run's seed; with the round number it fixes every random choice of the method."""


async def play_round(
    client: Client,
    method_name: str,
    settings: MethodSettings,
    options: Options,
    store: StateStore,
    llm: LLM,
    log: Log,
) -> tuple[Stop, int]:
    """Play the current round; returns why it ended and how many candidates it committed."""
    served = await _served_tools(client)
    cls = CLASSES[method_name]
    refusal = missing_tools(method_name, served, cls.needs)
    if refusal is not None:
        log.note(refusal)
        return "refused", 0
    session = RunSession(client, served)
    current = await session.round()
    number = current["round"]
    if current["state"] != "proposing":
        log.note(f"round {number} is {current['state']}, not proposing: nothing to write")
        return "refused", 0
    # The method's own batch, within the round's N_max and the samples left.
    size = min(settings.batch_size, current["n_max"], current["samples_max"] - current["samples_used"])
    await session.onto_main()
    state = store.load() or BaselineState(method=method_name, settings=settings.model_dump(mode="json"))
    if state.method != method_name:
        log.note(f"the state in {store.folder} belongs to baseline:{state.method}, not {method_name}")
        return "refused", 0
    method = cls(settings, state.memory)
    ctx = Context(
        session=session,
        llm=llm,
        task=await session.task(),
        round=number,
        size=size,
        samples_max=current["samples_max"],
        rng=random.Random(f"{options.seed}:{method_name}:{number}"),
        log=log,
    )
    turn = _Turn(method_name, method, ctx, state, LedgerEntry(round=number), store)
    state.ledger.append(turn.entry)
    try:
        return await turn.play()
    except BaseException:
        turn.keep_spent_calls()
        raise


async def _served_tools(client: Client) -> set[str]:
    served: set[str] = set()
    cursor = None
    while True:
        page = await client.list_tools(cursor=cursor)
        served |= {tool.name for tool in page.tools}
        cursor = page.next_cursor
        if cursor is None:
            return served


@dataclass
class _Turn:
    """The round in play: the method, its context and state, and the ledger entry its calls go in."""

    name: str
    method: Method
    ctx: Context
    state: BaselineState
    entry: LedgerEntry
    store: StateStore

    async def play(self) -> tuple[Stop, int]:
        """Take in the last batch's results, write this round's batch (or the one a crash left), commit."""
        pending, number = self.state.pending, self.ctx.round
        if pending is not None and pending.round < number:
            await self._take_in(pending)
        pending = self.state.pending
        if pending is not None and pending.round == number:
            if not await self._write_again(pending):
                return "refused", 0
        else:
            stop = await self._propose()
            if stop is not None:
                return stop, 0
        return await self._commit()

    def save(self, pending: Pending | None) -> None:
        self.entry.roles = self._spent()
        self.state.pending, self.state.memory = pending, self.method.dump()
        self.store.save(self.state)

    async def _take_in(self, pending: Pending) -> None:
        results = await self.ctx.session.results(pending.round)
        trained = {e.index: e for e in results}
        self.ctx.log.note(
            f"round {pending.round}: {len(trained)} of {len(pending.proposals)} candidates trained"
        )
        await self.method.observe(self.ctx, pending, trained)
        self.save(None)

    async def _write_again(self, pending: Pending) -> bool:
        log = self.ctx.log
        log.note(
            f"round {self.ctx.round}: its batch was written before a crash; writing the same files again"
        )
        for proposal in pending.proposals:
            refused = await self.ctx.session.write(proposal.index, proposal.code)
            if refused is not None:
                log.note(f"reward{proposal.index}.py refused on the second writing: {refused}")
                return False
        self.ctx.proposals = list(pending.proposals)
        return True

    async def _propose(self) -> Stop | None:
        """The method's new batch, saved as pending; why the round stops here when it has none."""
        ctx, number = self.ctx, self.ctx.round
        if ctx.size < 1:
            ctx.log.note(f"round {number}: no sample is left")
            return "refused"
        await self.method.propose(ctx)
        written = [
            {"index": p.index, **{k: v for k, v in p.meta.items() if k != "reply"}} for p in ctx.proposals
        ]
        self.state.decisions[str(number)] = {**self.method.decision, "proposals": written}
        self.entry.written = len(ctx.proposals)
        if not ctx.proposals:
            self.save(None)
            ctx.log.note(f"round {number}: no usable candidate came out of the model")
            return "no_candidate"
        self.save(Pending(round=number, proposals=ctx.proposals))
        return None

    async def _commit(self) -> tuple[Stop, int]:
        ctx = self.ctx
        await ctx.session.note(self.method.notes(ctx))
        summary = ", ".join(sorted({str(p.meta.get("operator", "candidate")) for p in ctx.proposals}))
        done = await ctx.session.commit(f"baseline {self.name}: {len(ctx.proposals)} candidates ({summary})")
        ctx.log.note(f"round {ctx.round} committed as {done['commit'][:12]} on {done['branch']}")
        return "committed", len(ctx.proposals)

    def keep_spent_calls(self) -> None:
        """Whatever broke the round (the endpoint, the session), the calls already spent go in the
        ledger; the method's memory stays as it was last saved."""
        self.entry.roles = self._spent()
        if self.entry.roles:
            state = self.state
            spent = self.store.load() or BaselineState(method=self.name, settings=state.settings)
            ledger = [*spent.ledger[: len(state.ledger) - 1], self.entry]
            self.store.save(spent.model_copy(update={"ledger": ledger}))

    def _spent(self) -> dict[Role, RoleUsage]:
        return {role: tally.model_copy() for role, tally in self.ctx.llm.roles.items() if tally.requests}


def usage_of(llm: LLM, stop: Stop, candidates: int) -> Usage:
    return Usage.of(llm.roles, candidates, stop)
