"""The options of one search (`RunOptions`) and the frozen configuration made of them (`RunConfig`),
written once as `run.toml` and read back on resume.

`RunOptions` is the one list of a search's settings: `arbo run`'s options are generated from its fields
(arbo_mcp/cli/options.py), an experiment arm is a partial of it (arbo_mcp/experiments/spec.py), and
run.toml is it plus the run's identity (`run_id`, `isolation`, `created`). What is chosen per
invocation is never frozen and is not here: where candidates train (executor_options.py), the Rerun
stream (rerun_options.py), `--runs-dir` and `--resume` (arbo_mcp/cli/run_dir.py).
"""

from __future__ import annotations

import re
import tomllib
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from arbo_mcp.host.agents.kinds import kind_of, own_n_max
from arbo_mcp.host.agents.names import NONE as NONE  # run_cli's name for it
from arbo_mcp.host.agents.names import SCRIPTED
from arbo_mcp.host.errors import RunTomlError
from arbo_mcp.host.model_options import NAMING, Option, describe, option_fields, spelt
from arbo_mcp.host.schedule import ScheduleConfig
from arbo_mcp.shared.atomic import write_atomic
from arbo_mcp.workspace.variants import History, Variant

DEFAULT_N_MAX = 4
"""Candidates per round when `--n-max` is not given and the agent has no batch of its own."""


def default_n_max(agent: str, settings: list[str]) -> int:
    """N_max for a run that does not set it: a baseline's batch size, else `DEFAULT_N_MAX`."""
    return own_n_max(agent, settings) or DEFAULT_N_MAX


Prune = Literal["none", "median", "halving"]
"""`--prune`: none, or one of the oracle's stopping rules (`oracle.STOP_RULES`, which a test compares)."""

RunId = Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")]
"""A run directory's name: letters, digits, '.', '_' and '-', at most 100, starting with a letter or
digit. (pydantic matches with Rust's regex, where `$` is the end of the text: no trailing newline.)"""
SEED_MAX = 2**32 - 1
"""The largest training seed numpy takes."""


class RunOptions(BaseModel):
    """Everything that fixes a search: `arbo run`'s options, an experiment arm's keys, and run.toml's
    content with the run's identity (`RunConfig`). Each field's docstring is its `--help` text, its
    default the one default (see host/model_options.py for how fields become options)."""

    model_config = ConfigDict(frozen=True, extra="forbid", use_attribute_docstrings=True)

    task: Annotated[str, Option(metavar="TASK")]
    """Registered task id (see `arbo tasks`)."""
    profile: str = "standard"
    """Budget profile of every candidate's training (see `arbo tasks`)."""
    seed: int = Field(0, ge=0, le=SEED_MAX)
    """Training seed of every candidate (and the scripted proposer's seed)."""
    budget: int = Field(ge=1)
    """Trained candidates over the whole search (samples), failures and repeats included."""
    max_attempts: Annotated[int, Field(ge=1), Option(computed_default="2 x budget")]
    """Rounds over the whole search, rounds without a commit included."""
    n_max: Annotated[
        int,
        Field(ge=1),
        Option(
            computed_default=f"{DEFAULT_N_MAX}; a baseline's own batch size for --agent baseline:<method>"
        ),
    ]
    """Candidates per round: the most candidate files one round may hold."""
    train_budget: Annotated[int | None, Field(ge=1), Option(metavar="N")] = None
    """Training over the whole search, in the task's budget unit (timesteps, or training episodes for
    traffic): no round opens once the run's candidates have trained N (the sum of their `trained`), so
    the last round may pass it. Unset, only the sample and attempt budgets end the search."""
    schedule: Annotated[ScheduleConfig, Option(keys=(("kind", "schedule"),))] = ScheduleConfig()
    """The schedule's kind and ψ's constants n0, mu, nu (the options `schedule`, `n0`, `mu`, `nu`)."""
    history: History = "full"
    """What the agent may read of the search: the full history, no belief (analysis.md), no observations
    (only the incumbent and the last round), or observations through a retriever (embedding similarity
    or the Generative Agents rule). See docs/ablations.md."""
    prune: Prune = "none"
    """Stop hopeless candidates early (docs/pruning.md): none trains every candidate its whole profile
    (the paper's protocol); median stops one whose best so far trails the median of the run's fully
    trained candidates at the same point by more than a margin; halving keeps the better half of each
    round at 1/4 and 1/2 of the budget, and whatever is within the margin of the cut. A stopped candidate
    is scored on the checkpoints it reached and never becomes the incumbent."""
    agent: str = SCRIPTED
    """The proposer: scripted (offline proposer), claude, codex, gemini, openai (built-in loop over any
    Chat Completions endpoint), baseline:eureka|revolve|rf-agent|rstar|shinka (a baseline search method
    over the same endpoint), none (persistent: a connected agent commits), or 'command:<shell command>'
    (round prompt on stdin, MCP server command in $ARBO_MCP_COMMAND)."""
    agent_env: Annotated[list[str], Option(metavar="NAME")] = []
    """A host environment variable the agent may see (its API key); repeat. Nothing else is passed."""
    agent_args: Annotated[list[str], Option(key="agent_arg", metavar="ARG")] = []
    """An extra argument for the agent's command line (claude, codex, gemini, and the built-in scripted
    and openai proposers, e.g. --temperature 0.7), or a baseline's setting as key=value
    (docs/baselines.md); repeat."""
    model: str | None = None
    """The agent's model (claude, codex, gemini, openai, baseline:*)."""
    base_url: str | None = None
    """Chat Completions endpoint of --agent openai or baseline:*, e.g. http://127.0.0.1:8000/v1."""
    api_key_env: str = "OPENAI_API_KEY"
    """Variable holding the API key of --agent openai or baseline:* (passed to the agent, never written
    down)."""
    round_timeout: float = Field(1800.0, gt=0, allow_inf_nan=False)
    """Seconds per agent run; past it the agent's process group is killed."""
    unsafe_agent: bool = False
    """Run an agent that has a shell (claude, codex, gemini, command:) without a sandbox. It could then
    read and forge the run's results."""

    @property
    def variant(self) -> Variant:
        """The run's two ablation switches, as the prompts, the server and the commit check take them."""
        return Variant(history=self.history, schedule=self.schedule.kind)

    @model_validator(mode="before")
    @classmethod
    def _computed_defaults(cls, data: Any) -> Any:
        # Unset, max_attempts is 2 x budget and n_max the agent's batch or DEFAULT_N_MAX; from options
        # of the wrong type nothing is computed (their own errors say what is wrong).
        if not isinstance(data, dict):
            return data
        data = dict(data)
        budget = data.get("budget")
        if (
            data.get("max_attempts") is None
            and isinstance(budget, int)
            and not isinstance(budget, bool)
            and budget >= 1
        ):
            data["max_attempts"] = 2 * budget
        agent, settings = data.get("agent", SCRIPTED), data.get("agent_args", [])
        if data.get("n_max") is None and isinstance(agent, str) and _strings(settings):
            data["n_max"] = default_n_max(agent, list(settings))
        return data

    @field_validator("agent")
    @classmethod
    def _known_agent(cls, agent: str, info: ValidationInfo) -> str:
        kind_of(agent, spelt(info, "agent"))
        return agent

    @field_validator("agent_env")
    @classmethod
    def _variable_names(cls, names: list[str], info: ValidationInfo) -> list[str]:
        for name in names:
            if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
                raise ValueError(f"{spelt(info, 'agent_env')} {name!r} is not an environment variable name")
        return sorted(set(names))

    @model_validator(mode="after")
    def _openai_needs_an_endpoint(self, info: ValidationInfo) -> RunOptions:
        if kind_of(self.agent).endpoint and (not self.base_url or not self.model):
            raise ValueError(
                f"{spelt(info, 'agent')} {self.agent} needs {spelt(info, 'base_url')} and {spelt(info, 'model')}"
            )
        return self

    @model_validator(mode="after")
    def _baseline_batch(self, info: ValidationInfo) -> RunOptions:
        batch = own_n_max(self.agent, self.agent_args)
        if batch is not None and self.n_max != batch:
            n_max, agent_arg = spelt(info, "n_max"), spelt(info, "agent_arg")
            raise ValueError(
                f"{spelt(info, 'agent')} {self.agent} proposes {batch} candidates a round (its batch), so N_max "
                f"is {batch}: leave {n_max} out, or change the batch with {agent_arg} (see docs/baselines.md)"
            )
        return self


def _strings(value: Any) -> bool:
    return isinstance(value, list | tuple) and all(isinstance(v, str) for v in value)


class NewRun(BaseModel):
    """How `arbo run` makes a new run, besides its options: resolved into the run's identity (its name
    and its isolation) when run.toml is written, and never frozen as given."""

    model_config = ConfigDict(frozen=True, extra="forbid", use_attribute_docstrings=True)

    run_id: Annotated[RunId | None, Option(computed_default="<task>-<UTC time>-s<seed>")] = None
    """Name of the run directory."""
    agent_sandbox: Literal["auto", "bwrap", "none"] = "auto"
    """Isolate each agent run with bubblewrap (it sees the workspace, its HOME and the network, never
    host/): auto uses it where it works; none runs agents as you."""


class RunConfig(RunOptions):
    """A search as run.toml freezes it: its options and its identity."""

    run_id: RunId
    """Name of the run directory under the runs folder."""
    isolation: Literal["bwrap", "none"] = "bwrap"
    """How each agent run is isolated: `bwrap` (it sees the workspace, its HOME and the network, never
    `host/`) or `none` (it runs as the host's user and could forge results); `--agent-sandbox` resolved."""
    created: str = ""
    """When the run was created (UTC, ISO 8601)."""

    @classmethod
    def of(cls, options: RunOptions, *, run_id: str, isolation: str, created: str) -> RunConfig:
        """The run made of `options` under this identity."""
        return cls(**options.model_dump(), run_id=run_id, isolation=isolation, created=created)

    @property
    def options(self) -> RunOptions:
        """The options alone, without the identity."""
        return RunOptions(**self.model_dump(include=set(RunOptions.model_fields)))


def new_run_id(task: str, seed: int, now: datetime | None = None) -> str:
    """`<task>-<UTC time>-s<seed>`, e.g. `reacher-20261213-213000-s0`."""
    stamp = (now or datetime.now(UTC)).strftime("%Y%m%d-%H%M%S")
    return f"{re.sub(r'[^A-Za-z0-9._-]', '-', task)}-{stamp}-s{seed}"


def write_run_toml(path: Path, config: RunConfig) -> None:
    """Write `config` as TOML, read-only: the run's frozen configuration."""
    data = config.model_dump()
    data = {"run_id": data.pop("run_id"), **data}
    schedule = data.pop("schedule")
    lines = ["# Frozen configuration of this search; `arbo run --resume` reads it back.", ""]
    # TOML has no null: an unset option is left out and read back as its default.
    lines += [f"{key} = {_toml_value(value)}" for key, value in data.items() if value is not None]
    lines += ["", "[schedule]"]
    lines += [f"{key} = {_toml_value(value)}" for key, value in schedule.items()]
    write_atomic(path, ("\n".join(lines) + "\n").encode(), mode=0o444)


def read_run_toml(path: Path) -> RunConfig:
    """The run.toml at `path`; RunTomlError, saying what to do, if it is missing, not TOML or not a run's."""
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise RunTomlError(f"{path} does not exist: {Path(path).parent} is not a run directory") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as error:
        raise RunTomlError(_damaged(path, f"it cannot be read as TOML: {error}")) from None
    try:
        return RunConfig.model_validate(data, context={NAMING: lambda key: key})
    except ValidationError as error:
        fields = option_fields(RunConfig)
        problems = describe(RunConfig, error, lambda key: ".".join(fields[key].path))
        raise RunTomlError(_damaged(path, "; ".join(p.rstrip(".") for p in problems))) from None


def _damaged(path: Path, why: str) -> str:
    return (
        f"{path} is not a run's frozen configuration ({why}). `arbo run` writes it once, read-only: "
        "restore it from a copy of the run, or start a new run."
    )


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
