"""A round's observation line, from its journal entries and the log before it, and the acceptance rule.

The round and its mode are its `round_opened`'s; its commit and candidates, the commit check and the
evaluation the host journalled.

Pure: the same entries and the same earlier lines give the same line, which is what lets a resumed
round append exactly the line the crashed host would have.

- decision: `no_commit` when the round has no valid commit; else `accepted` when its best score (its
  `reward`, over the candidates that trained their whole profile and scored) beats the incumbent's, or
  no incumbent exists; else `rejected`. The incumbent is the best fully trained candidate of the latest
  accepted round, which the rule makes the best so far. A candidate a stopping rule (--prune) ended early
  is scored on a partial curve, for the agent to learn from, but counts in neither: a round of stopped
  candidates alone is `rejected`, and the incumbent a run returns trained its whole profile.
- budget: a round costs one attempt and one sample per candidate it trained (failures and repeats too).
- events: the round's journalled host events, then the commit check's (files dropped, an invalid commit).
- tokens: the round's `agent_done` tokens, plus those a session reported on its way out when it ended
  in this round (`session_ended`); a sum is unknown (None) where any part left a count out.
"""

from __future__ import annotations

from arbo_mcp.host.commit_check import CommitCheck
from arbo_mcp.host.journal import AgentDone, HostEventRecorded, JournalEntry, RoundOpened, SessionEnded
from arbo_mcp.workspace import CandidateRecord, Incumbent, Observation, Raw, TokenUsage


def observation_of(
    check: CommitCheck, records: list[CandidateRecord], entries: list[JournalEntry], before: list[Observation]
) -> Observation:
    """The line of the round whose journal `entries` (its `round_opened` among them) these are, with its
    commit `check` and candidate `records`, after the lines `before` it."""
    opened = [e for e in entries if isinstance(e, RoundOpened)][-1]
    common = {
        "round": opened.round,
        "mode": opened.mode,
        "samples_used": (before[-1].samples_used if before else 0) + len(records),
        "attempts_used": (before[-1].attempts_used if before else 0) + 1,
        "events": [e.host_event for e in entries if isinstance(e, HostEventRecorded)] + check.events,
        "tokens": round_tokens(entries),
    }
    if check.commit is None:
        return Observation(decision="no_commit", reward=None, **common)
    scores = [r.score for r in records if r.fully_trained]
    reward = max(scores) if scores else None
    incumbent = incumbent_of(before)
    accepted = reward is not None and (incumbent is None or reward > incumbent.score)
    return Observation(
        decision="accepted" if accepted else "rejected",
        reward=reward,
        commit=check.commit,
        branch=check.branch,
        parent=check.parent,
        raw=Raw(candidates=records),
        **common,
    )


def incumbent_of(observations: list[Observation]) -> Incumbent | None:
    """The best fully trained candidate of the latest accepted round (the acceptance rule makes it the
    best so far)."""
    incumbent = None
    for observation in observations:
        if observation.decision == "accepted":
            best = max((c for c in observation.raw.candidates if c.fully_trained), key=lambda c: c.score)
            incumbent = Incumbent(file=best.file, score=best.score, commit=observation.commit)
    return incumbent


def round_tokens(entries: list[JournalEntry]) -> TokenUsage | None:
    """A round's tokens: its (last) `agent_done`'s, plus a session's exit summary if it ended in it."""
    done = [e for e in entries if isinstance(e, AgentDone)]
    return sum_tokens(
        done[-1].tokens if done else None,
        *(e.tokens for e in entries if isinstance(e, SessionEnded)),
    )


def sum_tokens(*parts: TokenUsage | None) -> TokenUsage | None:
    """The sum of the known `parts`; each count is None if any part left it out."""
    known = [p for p in parts if p is not None]
    if len(known) <= 1:
        return known[0] if known else None

    def total(values: list[int | None]) -> int | None:
        return None if None in values else sum(v for v in values if v is not None)

    return TokenUsage(
        prompt_tokens=total([p.prompt_tokens for p in known]),
        completion_tokens=total([p.completion_tokens for p in known]),
    )
