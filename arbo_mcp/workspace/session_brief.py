"""The session brief: under the schedule `none`, what the one agent run of a search reads before the task
prompt: the budget and how a candidate gets scored through the tools, and nothing of the method (no
steering, no branch rules, no workflow: the paper's "one stock coding agent with the same task and
budget"). Where results come back is said per `Variant`: the history tools, `retrieve_history`, the last
round in `get_round`, or nowhere (`--history none`).
"""

from __future__ import annotations

from arbo_mcp.workspace.round_facts import RoundFacts
from arbo_mcp.workspace.variants import Variant

__all__ = ["render_session_brief"]

_STOCK = Variant(schedule="none")

_SESSION = """\
# Reward design

Design the training reward for the reinforcement-learning task below. Its description, reward \
contract and acceptance metric `{acceptance_key}` follow this text; the tools of the `arbo` MCP \
server are your only access to the workspace, a git repository in which you may work on any branch.

## Scoring a reward

Each round has a candidate folder (`get_round` names it; now round {round_number}, `{candidate_dir}`). \
Write candidates into it with `write_candidate` (reward1.py .. rewardN.py, N from 1 to {n_max}), then \
call `commit_round`: it commits the folder on the branch you are on and hands it to a trusted host, \
which trains one policy per file with a fixed RL configuration and scores it by `{acceptance_key}`. \
{results} No tool runs the environment or trains a policy.

## Budget

{max_samples} samples (one per candidate file, whether it works or not) in at most {max_attempts} \
rounds; used so far: {samples_used} samples and {attempts_used} rounds. A round without a commit costs \
a round and scores nothing.{deadline}

Your goal is the highest `{acceptance_key}` that any single candidate reaches within the budget. How \
you get there is up to you.

This session lasts for the whole search: after each `commit_round`, call `wait_for_next_round` with \
`after_round` set to the round you committed (call it again if it returns before a new round), and \
go on with the round it returns, until that round's state is `done`.
"""


def _results(variant: Variant) -> str:
    if not variant.results_shown:
        return (
            "No result comes back: this run shows you no score, curve or failure of any round, and every "
            "round starts from a fresh copy of the bootstrap commit, without the earlier rounds' folders, "
            "commits or branches."
        )
    if variant.history_tools:
        return (
            "The results (score, per-term training curves, traceback) then come back through "
            "`list_rounds`, `list_candidates`, `get_candidate`, `get_curves` and `get_traceback`."
        )
    if variant.retriever is not None:
        return "The results (score, per-term training curves, traceback) then come back through `retrieve_history`."
    return (
        "The results of the last round (score, per-term training curves, traceback) then come back in "
        "`get_round`'s `last_round`, and the best candidate so far in its `incumbent`."
    )


def render_session_brief(facts: RoundFacts, variant: Variant = _STOCK) -> str:
    """The brief of the round `facts` describes (its incumbent is not said): the text the session prompt
    puts before the task prompt."""
    return _SESSION.format(
        acceptance_key=facts.acceptance_key,
        candidate_dir=facts.candidate_dir,
        round_number=facts.round_number,
        n_max=facts.n_max,
        results=_results(variant),
        max_samples=facts.max_samples,
        max_attempts=facts.max_attempts,
        samples_used=facts.samples_used,
        attempts_used=facts.attempts_used,
        deadline=f" This round's commit is due by {facts.deadline}." if facts.deadline else "",
    )
