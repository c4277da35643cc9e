"""The frozen configuration of one search, written once as `run.toml` and read back on resume."""

from __future__ import annotations

import re
import tomllib
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from arbo_mcp.host.agents.kinds import kind_of, own_n_max
from arbo_mcp.host.agents.names import NONE as NONE  # run_cli's name for it
from arbo_mcp.host.agents.names import SCRIPTED
from arbo_mcp.host.schedule import ScheduleConfig
from arbo_mcp.shared.atomic import write_atomic
from arbo_mcp.workspace.variants import History, Variant

DEFAULT_N_MAX = 4
"""Candidates per round when `--n-max` is not given and the agent has no batch of its own."""


def default_n_max(agent: str, settings: list[str]) -> int:
    """N_max for a run that does not set it: a baseline's batch size, else `DEFAULT_N_MAX`."""
    return own_n_max(agent, settings) or DEFAULT_N_MAX


class RunConfig(BaseModel):
    """Everything that fixes a search: task, budget, schedule, seed and the proposer."""

    model_config = ConfigDict(frozen=True, extra="forbid", use_attribute_docstrings=True)

    run_id: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")
    """Name of the run directory under the runs folder."""
    task: str
    """Registered task id."""
    profile: str = "standard"
    """Budget profile of every candidate's training."""
    seed: int = 0
    """Training seed of every candidate (and the scripted proposer's seed)."""
    budget: int = Field(ge=1)
    """Samples: trained candidates over the whole search, failures and repeats included."""
    max_attempts: int = Field(ge=1)
    """Rounds over the whole search, rounds without a commit included."""
    n_max: int = Field(ge=1)
    """Most candidate files one round may hold."""
    schedule: ScheduleConfig = ScheduleConfig()
    """The schedule's kind (`--schedule`: alternating, explore-only, exploit-only, none) and ψ's
    constants n0, mu, nu."""
    history: History = "full"
    """What the agent may read of the search (`--history`: full, no-belief, no-observations,
    retrieval-embed, retrieval-ga); see docs/ablations.md."""
    agent: str = SCRIPTED
    """`scripted` (the offline proposer), `claude`, `codex`, `gemini`, `openai` (the built-in loop),
    `baseline:<method>` (eureka, revolve, rf-agent, rstar, shinka), `none` (persistent: whoever is
    connected commits) or `command:<shell command>` (the round prompt on stdin)."""
    agent_env: list[str] = []
    """Names of the host's environment variables the agent may see (API keys); nothing else secret is passed."""
    agent_args: list[str] = []
    """Extra arguments appended to the agent's command line (Codex's `-c key=value`, the openai loop's
    `--temperature 0.7`, the scripted proposer's `--explore-sigma 0.4`); a baseline's `key=value` method
    settings."""
    model: str | None = None
    """The agent's model (`--model` of the CLI agents and of the OpenAI-compatible loop)."""
    base_url: str | None = None
    """Chat Completions endpoint of the `openai` agent."""
    api_key_env: str = "OPENAI_API_KEY"
    """Variable holding the `openai` agent's API key (passed to the agent, never written down)."""
    round_timeout: float = Field(1800.0, gt=0)
    """Seconds the host waits for one agent run before it kills the agent's process group."""
    isolation: Literal["bwrap", "none"] = "bwrap"
    """How each agent run is isolated: `bwrap` (it sees the workspace, its HOME and the network, never
    `host/`) or `none` (it runs as the host's user and could forge results)."""
    unsafe_agent: bool = False
    """The user allowed a shell-capable agent to run with `isolation = "none"` (`--unsafe-agent`)."""
    created: str = ""
    """When the run was created (UTC, ISO 8601)."""

    @property
    def variant(self) -> Variant:
        """The run's two ablation switches, as the prompts, the server and the commit check take them."""
        return Variant(history=self.history, schedule=self.schedule.kind)

    @field_validator("agent")
    @classmethod
    def _known_agent(cls, agent: str) -> str:
        kind_of(agent)
        return agent

    @field_validator("agent_env")
    @classmethod
    def _variable_names(cls, names: list[str]) -> list[str]:
        for name in names:
            if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
                raise ValueError(f"--agent-env {name!r} is not an environment variable name")
        return sorted(set(names))

    @model_validator(mode="after")
    def _openai_needs_an_endpoint(self) -> RunConfig:
        if kind_of(self.agent).endpoint and (not self.base_url or not self.model):
            raise ValueError(f"--agent {self.agent} needs --base-url and --model")
        return self

    @model_validator(mode="after")
    def _baseline_batch(self) -> RunConfig:
        batch = own_n_max(self.agent, self.agent_args)
        if batch is not None and self.n_max != batch:
            raise ValueError(
                f"--agent {self.agent} proposes {batch} candidates a round (its batch), so N_max is {batch}: "
                "leave --n-max out, or change the batch with --agent-arg (see docs/baselines.md)"
            )
        return self


def new_run_id(task: str, seed: int, now: datetime | None = None) -> str:
    """`<task>-<UTC time>-s<seed>`, e.g. `reacher-20261213-213000-s0`."""
    stamp = (now or datetime.now(UTC)).strftime("%Y%m%d-%H%M%S")
    return f"{re.sub(r'[^A-Za-z0-9._-]', '-', task)}-{stamp}-s{seed}"


def write_run_toml(path: Path, config: RunConfig) -> None:
    """Write `config` as TOML, read-only: the run's frozen configuration."""
    data = config.model_dump()
    schedule = data.pop("schedule")
    lines = ["# Frozen configuration of this search; `arbo run --resume` reads it back.", ""]
    # TOML has no null: an unset option is left out and read back as its default.
    lines += [f"{key} = {_toml_value(value)}" for key, value in data.items() if value is not None]
    lines += ["", "[schedule]"]
    lines += [f"{key} = {_toml_value(value)}" for key, value in schedule.items()]
    write_atomic(path, ("\n".join(lines) + "\n").encode(), mode=0o444)


def read_run_toml(path: Path) -> RunConfig:
    with open(path, "rb") as f:
        return RunConfig.model_validate(tomllib.load(f))


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        escaped = value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n").replace("\t", "\\t")
        return f'"{escaped}"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"run.toml holds no {type(value).__name__} values")
