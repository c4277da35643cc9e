"""The ablation switches of one run: which history the agent gets and which schedule steers it.

`arbo run --history ... --schedule ...` freezes both in `run.toml`; the host renders its prompts and
launches from them, and passes them to the MCP server on its command line. Every part that changes
with a switch asks a `Variant` what to do, so the rules live here once (docs/ablations.md says what
an agent sees under each).

One fact of the task changes the surface too: a task that records no trajectories (one scored on its
training episodes, such as traffic) is not offered `get_trajectories`. `Variant.for_task` folds it in;
the host takes it from the task spec, the server from the task's facts file (`.arbo/task.json`).

Standard library only: the prompts module and the agent-facing server import it.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, get_args

__all__ = [
    "HISTORIES",
    "HISTORY_TOOLS",
    "SCHEDULES",
    "History",
    "Schedule",
    "Variant",
    "VariantError",
    "read_variant",
]

History = Literal["full", "no-belief", "no-observations", "retrieval-embed", "retrieval-ga", "none"]
"""What the agent may read of the search so far (the paper's Section 5, "History Representation"):

- `full`: observations through the history tools and the mirror, and the belief (analysis.md);
- `no-belief`: the observations, but no analysis.md, no write_analysis and no commit messages;
- `no-observations`: the belief and a bounded context only, the round with the incumbent and the last
  round's observation line; no history tools, no mirror;
- `retrieval-embed`, `retrieval-ga`: the belief, and the observations only through
  `retrieve_history(query, k)`, ranked by embedding similarity or by the Generative Agents rule;
- `none`: the IID control: nothing of any earlier round, neither its results nor its code nor notes.
  Every round's workspace is a fresh copy of the bootstrap commit, the round carries no incumbent, and
  the schedule reads no acceptance record; the host still scores and records everything.
"""

Schedule = Literal["alternating", "explore-only", "exploit-only", "none"]
"""Which steering prompt each round gets (the paper's "Exploration vs. Exploitation" ablation):

- `alternating`: the schedule ψ of Algorithm 1;
- `explore-only`, `exploit-only`: always that steering prompt;
- `none`: no framework, one stock agent for the whole budget: no steering prompt, no branch
  discipline, only the task prompt, the budget and the tools, launched once.
"""

HISTORIES: tuple[History, ...] = get_args(History)
SCHEDULES: tuple[Schedule, ...] = get_args(Schedule)

_ALWAYS = frozenset(
    {
        "get_round",
        "read_file",
        "search_files",
        "list_files",
        "get_lineage",
        "diff",
        "checkout",
        "merge",
        "write_candidate",
        "commit_round",
        "wait_for_next_round",
    }
)
HISTORY_TOOLS = frozenset(
    {"list_rounds", "list_candidates", "get_candidate", "get_curves", "get_traceback", "get_trajectories"}
)
"""The tools that read the observations directly; the restricted histories do not serve them."""


class VariantError(ValueError):
    """A history or schedule name that does not exist, or a run.toml that cannot say."""


@dataclass(frozen=True)
class Variant:
    """One run's pair of switches; the defaults are the full method."""

    history: History = "full"
    schedule: Schedule = "alternating"
    trajectories: bool = field(default=True, compare=False)
    """The task records trajectories of its scored policies, so `get_trajectories` is served: a fact of
    the task (`Variant.for_task`), not a switch of `arbo run`, so two variants that differ only in it
    are equal."""

    def __post_init__(self) -> None:
        if self.history not in HISTORIES:
            raise VariantError(f"history {self.history!r}: choose one of {', '.join(HISTORIES)}")
        if self.schedule not in SCHEDULES:
            raise VariantError(f"schedule {self.schedule!r}: choose one of {', '.join(SCHEDULES)}")

    def for_task(self, records_trajectories: bool) -> Variant:
        """This variant on a task that does (or does not) record trajectories."""
        return Variant(self.history, self.schedule, trajectories=records_trajectories)

    @property
    def belief(self) -> bool:
        """The agent keeps analysis.md (and writes it with write_analysis) and commit messages."""
        return self.history not in ("no-belief", "none")

    @property
    def history_tools(self) -> bool:
        """list_rounds, list_candidates, get_candidate, get_curves, get_traceback and the observations
        resource are served, and read tools may read the mirror."""
        return self.history in ("full", "no-belief")

    @property
    def mirror(self) -> bool:
        """The host keeps `.arbo_history/observations.jsonl` in the workspace (the server reads it)."""
        return self.history not in ("no-observations", "none")

    @property
    def retriever(self) -> Literal["embed", "ga"] | None:
        """Which retriever `retrieve_history` ranks with, or None where the tool is not served."""
        if self.history == "retrieval-embed":
            return "embed"
        if self.history == "retrieval-ga":
            return "ga"
        return None

    @property
    def bounded_context(self) -> bool:
        """round.json carries the last round's observation line (`last_round`)."""
        return self.history == "no-observations"

    @property
    def results_shown(self) -> bool:
        """The agent learns something of earlier rounds' results: round.json's incumbent, the training
        progress of an evaluating round, and a schedule ψ that reads the acceptance record. False under
        `none`, where ψ sees an empty record (so `alternating` explores every round)."""
        return self.history != "none"

    @property
    def fresh_workspace(self) -> bool:
        """Every round's workspace is a fresh copy of the bootstrap commit (host/fresh_workspace.py):
        no earlier round's branches, commits, objects or files."""
        return self.history == "none"

    @property
    def steered(self) -> bool:
        """Each round publishes a steering prompt, explore or exploit."""
        return self.schedule != "none"

    @property
    def branch_discipline(self) -> bool:
        """main and explore/<name> only, explore branches from bootstrap, one commit per round."""
        return self.schedule != "none"

    @property
    def session(self) -> bool:
        """The host launches the agent once for the whole budget, not once per round."""
        return self.schedule == "none"

    @property
    def tools(self) -> frozenset[str]:
        """The names of the tools the MCP server serves under this variant: the contract with agents."""
        names = set(_ALWAYS)
        if self.history_tools:
            names |= HISTORY_TOOLS if self.trajectories else HISTORY_TOOLS - {"get_trajectories"}
        if self.belief:
            names.add("write_analysis")
        if self.retriever is not None:
            names.add("retrieve_history")
        return frozenset(names)

    def server_flags(self) -> list[str]:
        """The MCP server's command-line options that select this variant."""
        return ["--history", self.history, "--schedule", self.schedule]

    def label(self) -> str:
        return f"history {self.history}, schedule {self.schedule}"


def read_variant(run_toml: Path) -> Variant | None:
    """The variant a run's `run.toml` records (absent keys are the defaults); None if there is no file.

    Reads only the two keys, so the server needs nothing of the host's configuration model.
    """
    try:
        with open(run_toml, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        return None
    except (OSError, tomllib.TOMLDecodeError) as error:
        raise VariantError(f"{run_toml} cannot be read as TOML: {error}") from None
    schedule = data.get("schedule", {})
    kind = schedule.get("kind", "alternating") if isinstance(schedule, dict) else schedule
    return Variant(history=data.get("history", "full"), schedule=kind)
