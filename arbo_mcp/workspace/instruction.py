"""The instruction: the agent's manual for one round of the method, with the round's state filled in
(its folder, budget, incumbent and deadline), the workspace, the history it may read and the steps of
writing the round.

It carries the protocol of the method's published prompts (one commit per round, the budget and metric
slots, the observation log's field names) restated for this project's MCP tools, and says only what the
run's `Variant` serves (docs/ablations.md): no analysis.md without a belief, no observation log without
the history tools, nothing of earlier rounds under `--history none`.
"""

from __future__ import annotations

from arbo_mcp.workspace.round_facts import RoundFacts
from arbo_mcp.workspace.steering import IncumbentView
from arbo_mcp.workspace.variants import Variant

__all__ = ["render_instruction"]

_FULL = Variant()

_INSTRUCTION = """\
# Reward design: round {round_number}

You are the proposer in a search for a reward function. Each round you {read_history}write a batch \
of candidate rewards for the task, {record_reasoning}and commit the batch once. A trusted host, which no tool of yours can reach, then trains one policy per candidate and \
scores it with the task's fixed acceptance metric `{acceptance_key}`.

## This round

- round: {round_number}
- candidate folder: `{candidate_dir}` (reward1.py .. rewardN.py, N between 1 and {n_max})
- samples used: {samples_used} of {max_samples} (one per candidate file)
- attempts used: {attempts_used} of {max_attempts} (one per round, committed or not)
{incumbent}{deadline}
## What a reward is for

Your reward is a training signal and nothing more. The acceptance metric is fixed by the task: you \
cannot edit it, and copying it into your reward is not the aim. A reward whose own value climbs while \
`{acceptance_key}` stays flat is exactly the failure this search selects against.

## The workspace

- `env.py` (read-only): the whole task. It documents every state field your reward may read, with \
names, shapes, frames and units, and it holds the code that computes `{acceptance_key}`.
- `TASK.md`: the task prompt: description, reward contract, metric and budget.
{iterations}
{workspace_extra}
Nothing outside {yours} is yours to change.

{history_section}

{recorded}

## Reading the {what_is_read}

These tools only read:

{read_tools}

Long listings come in pages: when a result says it was truncated, ask again with its cursor.

## Writing the round

{steps}

Then stop and let the host evaluate. If your session lasts across rounds, call `wait_for_next_round` \
and begin the next round with `get_round`.
"""

_BELIEF_FILE = {
    "tools": "- `analysis.md`: your notes, overwritten every round. Keep your diagnoses and intent here; the \
observations themselves stay complete in the log.\n",
    "bounded": "- `analysis.md`: your notes, overwritten every round. Keep your diagnoses and intent here: \
besides the incumbent and the last round, it is all you will know of earlier rounds.\n",
    "retrieval": "- `analysis.md`: your notes, overwritten every round. Keep your diagnoses and intent here; \
the observations stay complete with the host, and `retrieve_history` brings back the ones you ask for.\n",
}

_ITERATIONS = (
    "- `iteration_NNN/`: one folder per round. Earlier folders are history; only this round's is trained."
)
_ITERATION_ALONE = (
    "- `{candidate_dir}/`: this round's folder, the only one: every round starts from the bootstrap "
    "commit, so no earlier round's folder is here."
)

_RECORDED = """Every candidate is recorded, not only the winners. A candidate that crashed still spent its \
sample and says nothing about the idea behind it: fix the crash before you judge the idea. Training is \
deterministic, so a file whose code repeats an earlier candidate is not trained again, is marked \
duplicate, and still costs a sample."""
_RECORDED_UNSEEN = """The host records every candidate and keeps the best; you will not see any of it. \
Training is deterministic, so a file whose code repeats an earlier candidate is not trained again and \
still costs a sample."""

_NO_HISTORY_SECTION = (
    "## No history\n\nThis run shows you nothing of earlier rounds: not their candidates, notes or "
    "branches (every round's workspace is a fresh copy of the bootstrap commit), and none of their "
    "results (scores, curves, failures). Each round stands on its own: propose the candidates you judge "
    "best from the task alone."
)

_MIRROR_FILE = "- `.arbo_history/observations.jsonl` (read-only): the host's log of every earlier round.\n"

_FIELDS = """`round`, `mode` (explore or exploit), `decision` (accepted, rejected or \
no_commit), `reward` (the round's best value of `{acceptance_key}`), `commit`, `branch`, `parent`, \
`samples_used`, `attempts_used`, and `raw.candidates[]` with one record per candidate: `file`, \
`score`, `metrics` (`{acceptance_key}_*`, `gpt_reward_*` and `rew_<term>_*` summaries), `series` (each \
term's curve over training), `error` (empty, a traceback, or a named failure: syntax, contract, \
exception, nan_reward, timeout, memory, duplicate), `train_log` (its tail), `code_sha` and `seconds`."""

_LOG_SECTION = "## The observation log\n\nOne line per round: " + _FIELDS

_LAST_ROUND_SECTION = (
    "## The last round\n\nThere is no observation log to read. `get_round` (also the resource "
    "`arbo://round/current`) carries the incumbent and, in `last_round`, the previous round's observation "
    "line, with its curves cut to a few points and its logs to their tails: "
    + _FIELDS
    + " Earlier rounds are not shown again."
)

_RETRIEVAL_SECTION = {
    "embed": "those whose code and analysis read most like your query (the similarity of their TF-IDF \
embeddings)",
    "ga": "those that rank highest by recency, importance (their score) and relevance to your query, \
summed (the Generative Agents rule)",
}

_OBSERVATIONS_SECTION = (
    "## The observations\n\nThe host records every candidate of every round, but you cannot list them: "
    "`retrieve_history(query, k)` returns the k a retriever selects, {how}. Each carries the round's "
    "`round`, `mode`, `decision`, `branch` and `commit`, and the candidate's `file`, `score`, `metrics`, "
    "`series`, `error`, `train_log` and `code_sha`, with its code and its round's `analysis.md`. In the "
    "host's log the fields are those of one line per round: " + _FIELDS
)

_READ_TOOLS = {
    "get_round": "this round's state: mode, steering prompt, budget, incumbent, bootstrap commit.",
    "list_rounds": "one summary per round.",
    "list_candidates": "candidates across rounds, filtered by round, score or failure kind, sorted, with \
only the fields you ask for.",
    "get_candidate": "one candidate's code and full record.",
    "get_curves": "a candidate's per-term training curves, downsampled.",
    "get_traceback": "why a candidate failed.",
    "get_trajectories": "a trained candidate's policy step by step: the state and action of a few \
training-distribution episodes.",
    "retrieve_history": "the k past observations a retriever selects for your query.",
    "read_file": "any workspace file, whole or a range of lines; start with `env.py`.",
    "search_files": "a regular-expression search over the workspace.",
    "list_files": "the workspace's files and their sizes, committed or not, optionally by a glob.",
    "get_lineage": "branches and commits, their parents, and the candidates and scores each commit holds.",
    "diff": "what changed between two versions; `diff()` alone shows your uncommitted work, new files "
    "included, against the branch head.",
}
_READ_TOOLS_RESTRICTED = {
    **_READ_TOOLS,
    "get_round": "this round's state: mode, steering prompt, budget, incumbent, bootstrap commit{last}.",
    "get_lineage": "branches and commits and their parents.",
}


def _history_section(variant: Variant, acceptance_key: str) -> str:
    if not variant.results_shown:
        return _NO_HISTORY_SECTION
    if variant.history_tools:
        text = _LOG_SECTION
    elif variant.retriever is not None:
        text = _OBSERVATIONS_SECTION.replace("{how}", _RETRIEVAL_SECTION[variant.retriever])
    else:
        text = _LAST_ROUND_SECTION
    return text.replace("{acceptance_key}", acceptance_key)


def _read_tools(variant: Variant) -> str:
    texts = _READ_TOOLS if variant.history_tools else _READ_TOOLS_RESTRICTED
    last = ", and the last round's observation line" if variant.bounded_context else ""
    lines = [
        f"- `{name}`: {text.replace('{last}', last)}" for name, text in texts.items() if name in variant.tools
    ]
    if not variant.results_shown:
        lines = [line.replace(" budget, incumbent,", " budget,") for line in lines]
    return "\n".join(lines)


def _steps(variant: Variant, n_max: int, acceptance_key: str) -> str:
    merging = " (and `merge` when exploiting)" if variant.results_shown else ""
    steps = [
        f"Get onto the branch the search mode below asks for, with `checkout`{merging}.",
        f"Call `write_candidate` once per candidate, with an index from 1 to {n_max} and the code. Each file "
        "is checked at once for syntax and the reward contract; a refused file costs nothing, so fix it and "
        "write it again.",
    ]
    if variant.belief:
        steps.append(
            "Call `write_analysis` to overwrite `analysis.md`: the evidence you used and one hypothesis per "
            f"candidate, saying what it changes and what you expect to see in `{acceptance_key}` and in its "
            "terms."
        )
        recorded = "this round's folder and `analysis.md`"
    else:
        recorded = "this round's folder"
    steps.append(
        f"Call `commit_round` exactly once. It records {recorded} in a single commit and hands the round to "
        "the host. Nothing is scored before that: a round that ends without a commit costs an attempt and "
        "earns nothing."
    )
    return "\n".join(f"{number}. {step}" for number, step in enumerate(steps, start=1))


_DEADLINE = "- deadline: {deadline}; a round not committed by then ends with no commit\n"


def _incumbent_line(incumbent: IncumbentView | None, variant: Variant) -> str:
    if not variant.results_shown:
        return ""
    if incumbent is None:
        return "- incumbent: none yet (no round has been accepted)\n"
    return f"- incumbent: `{incumbent.file}`, score {incumbent.score:.6g}, at commit `{incumbent.commit}`\n"


def render_instruction(facts: RoundFacts, variant: Variant = _FULL) -> str:
    """The agent's manual for the round `facts` describes, with its budget and incumbent filled in.

    It describes only what `variant` serves: no analysis.md without a belief, no observation log
    without the history tools. A schedule without steering has no instruction: its agent reads the
    session prompt (`prompts.render_session_prompt`).
    """
    if not variant.steered:
        raise ValueError("the schedule 'none' has no instruction: render its session prompt instead")
    kind = "tools" if variant.history_tools else "retrieval" if variant.retriever else "bounded"
    workspace_extra = (_BELIEF_FILE[kind] if variant.belief else "") + (
        _MIRROR_FILE if variant.history_tools else ""
    )
    return _INSTRUCTION.format(
        round_number=facts.round_number,
        candidate_dir=facts.candidate_dir,
        acceptance_key=facts.acceptance_key,
        n_max=facts.n_max,
        samples_used=facts.samples_used,
        max_samples=facts.max_samples,
        attempts_used=facts.attempts_used,
        max_attempts=facts.max_attempts,
        incumbent=_incumbent_line(facts.incumbent, variant),
        deadline=_DEADLINE.format(deadline=facts.deadline) if facts.deadline else "",
        read_history="read what earlier rounds found, " if variant.results_shown else "",
        record_reasoning="record your reasoning, " if variant.belief else "",
        iterations=_ITERATIONS
        if variant.results_shown
        else _ITERATION_ALONE.format(candidate_dir=facts.candidate_dir),
        workspace_extra=workspace_extra,
        recorded=_RECORDED if variant.results_shown else _RECORDED_UNSEEN,
        what_is_read="history" if variant.results_shown else "workspace",
        yours="this round's folder and `analysis.md`" if variant.belief else "this round's folder",
        history_section=_history_section(variant, facts.acceptance_key),
        read_tools=_read_tools(variant),
        steps=_steps(variant, facts.n_max, facts.acceptance_key),
    )
