"""The texts an agent reads each round, whole: its parts rendered by one module each and joined here.

They carry the protocol of the method's published prompts (branch discipline, one commit per round,
budget and metric slots, the observation log's field names) restated for this project's MCP tools.
Plain functions over plain values: these modules import only the standard library and pydantic, so the
MCP server renders the same texts the host hands to a per-round agent run.

The parts:

- the task prompt, `render_task_prompt(facts, ...)` (`task_prompt.py`): the contents of `TASK.md`;
- the instruction, `render_instruction(round_facts, variant)` (`instruction.py`): the agent's manual
  for one round, with the round's state filled in;
- the steering prompt, `steering_prompt(mode, bootstrap_sha=..., incumbent=..., plan=...)`
  (`steering.py`): the guidance of one round, saying whether there is an incumbent and what the
  schedule will do (`schedule_plan`);
- the session brief (`session_brief.py`): under the schedule `none`, the budget and how the tools
  score a candidate, nothing of the method.

The round's state the instruction and the brief fill in is one `RoundFacts` value (`round_facts.py`).
Joined here:

- `INSTRUCTION_NAME`, `INSTRUCTION_DESCRIPTION`: the name and one-line summary the server's prompt has.
- `render_round_prompt(round_facts, task_prompt, mode=..., bootstrap_sha=...)`: instruction, task prompt and steering prompt: the whole input of a
  per-round agent run.
- `render_session_prompt(round_facts, task_prompt)`: session brief and task prompt: the whole input of the one agent run
  of a search under the schedule `none`.
- `render_published_round(state, ...)`: either of the two for a published round.json.

Every renderer takes the run's `Variant` (default: the full method); the texts say only what the
variant's server serves (docs/ablations.md).
"""

from __future__ import annotations

from datetime import datetime
from typing import Protocol

from arbo_mcp.shared.vocabulary import Steering
from arbo_mcp.workspace.instruction import render_instruction
from arbo_mcp.workspace.round_facts import Incumbent, RoundFacts
from arbo_mcp.workspace.session_brief import render_session_brief
from arbo_mcp.workspace.steering import IncumbentView, ScheduleView, schedule_plan, steering_prompt
from arbo_mcp.workspace.task_prompt import render_task_prompt
from arbo_mcp.workspace.variants import Variant

__all__ = [
    "INSTRUCTION_DESCRIPTION",
    "INSTRUCTION_NAME",
    "Incumbent",
    "IncumbentView",
    "PublishedRound",
    "RoundFacts",
    "ScheduleView",
    "render_instruction",
    "render_published_round",
    "render_round_prompt",
    "render_session_prompt",
    "render_task_prompt",
    "schedule_plan",
    "steering_prompt",
]

INSTRUCTION_NAME = "reward_design"
INSTRUCTION_DESCRIPTION = (
    "Design a better training reward for a reinforcement-learning task: read the task and every past "
    "round through the tools, write this round's candidate rewards and notes, and commit them once."
)

_PART_SEPARATOR = "\n\n---\n\n"
_FULL = Variant()
_STOCK = Variant(schedule="none")


def _joined(*parts: str) -> str:
    return _PART_SEPARATOR.join(part.strip() for part in parts) + "\n"


def render_round_prompt(
    facts: RoundFacts, task_prompt: str, *, mode: Steering, bootstrap_sha: str, variant: Variant = _FULL
) -> str:
    """The whole input of one per-round agent run: instruction, task prompt, steering prompt.

    `task_prompt` is the text `render_task_prompt` made (the contents of `TASK.md`).
    """
    return _joined(
        render_instruction(facts, variant), task_prompt, steering_prompt(mode, bootstrap_sha=bootstrap_sha)
    )


def render_session_prompt(facts: RoundFacts, task_prompt: str, variant: Variant = _STOCK) -> str:
    """The whole input of the one agent run of a search under the schedule `none`: the session brief
    (the budget and how a candidate gets scored through the tools) and the task prompt; no steering, no
    branch rules, no workflow of the method."""
    return _joined(render_session_brief(facts, variant), task_prompt)


class PublishedRound(Protocol):
    """What the round prompt reads of a published round (records.RoundState has it)."""

    round: int
    candidate_dir: str
    n_max: int
    samples_used: int
    samples_max: int
    attempts_used: int
    attempts_max: int
    incumbent: IncumbentView | None
    deadline: datetime | None
    steering_prompt: str


def render_published_round(
    state: PublishedRound, task_prompt: str, acceptance_key: str, variant: Variant = _FULL
) -> str:
    """The round prompt of a published round.json: the input the host gives an agent run and the text
    the server's `reward_design` prompt serves, from one function so the two cannot drift. Under the
    schedule `none` it is the session prompt."""
    facts = RoundFacts(
        round_number=state.round,
        candidate_dir=state.candidate_dir,
        acceptance_key=acceptance_key,
        n_max=state.n_max,
        samples_used=state.samples_used,
        max_samples=state.samples_max,
        attempts_used=state.attempts_used,
        max_attempts=state.attempts_max,
        incumbent=state.incumbent,
        deadline=state.deadline.isoformat(timespec="seconds") if state.deadline else None,
    )
    if not variant.steered:
        return render_session_prompt(facts, task_prompt, variant)
    return _joined(render_instruction(facts, variant), task_prompt, state.steering_prompt)
