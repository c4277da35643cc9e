"""The experiment spec: arms x tasks x seeds, each arm a partial of one run's options (docs/experiments.md).

An arm's keys are the fields of the models `arbo run` parses its command line into, each under its
option's long name with underscores (host/model_options.py): `RunOptions` (what run.toml freezes),
`NewRun`'s `agent_sandbox`, and `ArmSwitches` below (given again each time a run resumes). The spec's
top-level options are defaults for every arm, and an arm is the defaults with its own on top. When the
spec loads, each arm is checked as a whole run's options by those same models, strictly (as TOML types
a value: a string is no number, a bool no count), so what `arbo run` would refuse fails here, before
anything starts, with one sentence per key naming the arm, the key and what is allowed. Each run's
command line is generated from its keys (`PlannedRun.argv`): the child parses the very options checked.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict

import tasks
from arbo_mcp.experiments.errors import SpecError
from arbo_mcp.host.model_options import OptionsError, argv, check, option_fields
from arbo_mcp.host.runconfig import SEED_MAX, NewRun, RunOptions

NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
"""An experiment's or an arm's name (a folder's): matched whole (`fullmatch`), so no newline ends it."""
MAX_SEEDS = 100
"""Seeds one experiment may list: each is a run per arm and task, and the live table reads them all."""
SPEC_KEYS = ("name", "task", "tasks", "seeds", "validate_seeds", "full_method", "arms")
"""The keys of the experiment itself; every other top-level key is a default `arbo run` option."""

RUNNER_OWNED = {
    "seed": "list the seeds once, at the top level: seeds = [0, 1]",
    "runs_dir": "each run lives under the experiment's runs/<arm>/",
    "run_id": "each run is named <task>-s<seed>",
    "resume": "running the experiment again resumes its unfinished runs",
    "rerun": "each run writes its own recording.rrd; one live viewer cannot serve many runs",
    **dict.fromkeys(
        ("executor", "ray_address", "ray_wait"),
        "where candidates train is chosen per invocation and never frozen into the experiment: give "
        "`arbo experiment run SPEC --executor ray [--ray-address ADDRESS]` instead",
    ),
}
"""`arbo run` options the runner sets itself, with what to do instead."""


class ArmSwitches(BaseModel):
    """`arbo run` options an arm may set that run.toml does not keep: each resume is given them again."""

    model_config = ConfigDict(frozen=True, extra="forbid", use_attribute_docstrings=True)

    no_rerun: bool = False
    """Write no Rerun recording (each of the arm's runs gets `arbo run --no-rerun`)."""


_PARTS: tuple[type[BaseModel], ...] = (RunOptions, NewRun, ArmSwitches)
ARM_KEYS: dict[str, type[BaseModel]] = {
    key: part
    for part in _PARTS
    for key in option_fields(part)
    if key not in RUNNER_OWNED and key != "task"  # every arm runs the experiment's tasks
}
"""The keys an arm (or the spec's top level) may set, each with the model that owns it."""


@dataclass(frozen=True)
class PlannedRun:
    """One search of the experiment: an arm on a task with a seed."""

    arm: str
    task: str
    seed: int
    options: dict[str, Any]
    """The arm's keys as the spec gives them (the spec's defaults with the arm's own on top)."""
    run: RunOptions = field(repr=False, compare=False)
    """Its options as `arbo run` will hold them (checked when the spec loaded)."""

    @property
    def run_id(self) -> str:
        return f"{self.task}-s{self.seed}"

    @property
    def key(self) -> str:
        """`<arm>/<task>-s<seed>`: the run's path under the experiment's runs/."""
        return f"{self.arm}/{self.run_id}"

    @property
    def profile(self) -> str:
        return self.run.profile

    @property
    def n_max(self) -> int:
        """Its candidates per round: the arm's `n_max`, else what `arbo run` picks (a baseline's batch)."""
        return self.run.n_max

    def argv(self) -> list[str]:
        """The `arbo run` arguments of a new run, without --runs-dir and --run-id."""
        words = argv(RunOptions, {"task": self.task, "seed": self.seed})
        for key, value in self.options.items():
            words += argv(ARM_KEYS[key], {key: value})
        return words

    def resume_argv(self) -> list[str]:
        """What `arbo run --resume` is given again: the arm's switches run.toml does not keep."""
        return argv(ArmSwitches, {k: v for k, v in self.options.items() if ARM_KEYS[k] is ArmSwitches})


@dataclass(frozen=True)
class ExperimentSpec:
    """A parsed, checked experiment spec."""

    name: str
    tasks: tuple[str, ...]
    seeds: tuple[int, ...]
    arms: dict[str, dict[str, Any]]
    """Each arm's own options by key, in the spec's order."""
    defaults: dict[str, Any]
    full_method: str
    """The arm the ablation table measures the others' losses against (docs/experiments.md)."""
    checked: dict[str, RunOptions] = field(repr=False, compare=False)
    """Each arm's options as checked (on the first task and seed; neither changes what is valid)."""
    validate_seeds: tuple[int, ...] = ()
    """The seeds each finished run's incumbent is retrained on (`arbo validate`); none: no validation.
    Disjoint from `seeds`, so no validation seed is one a search selected with."""

    def options(self, arm: str) -> dict[str, Any]:
        return {**self.defaults, **self.arms[arm]}

    def runs(self) -> list[PlannedRun]:
        """Every run, seed by seed: a stop half-way leaves every arm with the same seeds done."""
        return [
            PlannedRun(
                arm,
                task,
                seed,
                self.options(arm),
                self.checked[arm].model_copy(update={"task": task, "seed": seed}),
            )
            for seed in self.seeds
            for task in self.tasks
            for arm in self.arms
        ]


def load_spec(path: Path) -> ExperimentSpec:
    """Read and check the spec at `path`; raises SpecError saying what to fix."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SpecError(f"{path} does not exist: write one with `arbo experiment init {path}`") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"cannot read {path}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{path} is not valid TOML: {exc}") from None
    return parse_spec(data, str(path))


def parse_spec(data: dict[str, Any], where: str = "the spec") -> ExperimentSpec:
    """Check a spec's TOML data (see `load_spec`)."""
    name = data.get("name")
    if not isinstance(name, str) or not NAME.fullmatch(name):
        raise SpecError(
            f"{where}: set name = \"...\" (letters, digits, '.', '_', '-'): the experiment's folder name"
        )
    task_list = _tasks(data, where)
    seeds = _seeds(data.get("seeds"), where)
    validate_seeds = _validate_seeds(data, seeds, where)
    defaults = {k: v for k, v in data.items() if k not in SPEC_KEYS}
    _check_keys(defaults, where)
    arms = data.get("arms")
    if not isinstance(arms, dict) or not arms:
        raise SpecError(f"{where}: add at least one arm, a table [arms.<name>] with the options it changes")
    checked = {}
    for arm, own in arms.items():
        if not NAME.fullmatch(arm):
            raise SpecError(
                f"{where}: arm name {arm!r}: use letters, digits, '.', '_' and '-' (a folder name)"
            )
        if not isinstance(own, dict):
            raise SpecError(f"{where}: arms.{arm} must be a table [arms.{arm}] of options")
        if "task" in own or "tasks" in own:
            raise SpecError(f"{where}: [arms.{arm}] sets the task: every arm runs the top-level task(s)")
        _check_keys(own, f"{where}, [arms.{arm}]")
        checked[arm] = _check_arm(arm, own, defaults, task_list, seeds[0], where)
    full = data.get("full_method", next(iter(arms)))
    if full not in arms:
        raise SpecError(f"{where}: full_method = {full!r} is not an arm; the arms are {', '.join(arms)}")
    return ExperimentSpec(name, task_list, seeds, dict(arms), defaults, full, checked, validate_seeds)


def _tasks(data: dict[str, Any], where: str) -> tuple[str, ...]:
    if ("task" in data) == ("tasks" in data):
        raise SpecError(f'{where}: set task = "reacher" or tasks = ["reacher", ...] (one of the two)')
    found = [data["task"]] if "task" in data else data["tasks"]
    if not isinstance(found, list) or not found or not all(isinstance(t, str) for t in found):
        raise SpecError(f"{where}: tasks must be a list of task ids (see `arbo tasks`)")
    known = tasks.registered()
    for task in found:
        if task not in known:
            raise SpecError(f"{where}: unknown task {task!r}; registered tasks: {', '.join(known)}")
    if len(set(found)) != len(found):
        raise SpecError(f"{where}: tasks {found} repeat a task")
    return tuple(found)


def _seeds(seeds: object, where: str, key: str = "seeds") -> tuple[int, ...]:
    what = "each run's training seed" if key == "seeds" else "each run's incumbent is retrained on each"
    if (
        not isinstance(seeds, list)
        or not seeds
        or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds)
    ):
        raise SpecError(f"{where}: set {key} = [0, 1, ...], a list of integers ({what})")
    if len(set(seeds)) != len(seeds):
        raise SpecError(f"{where}: {key} {seeds} repeat a seed")
    outside = [s for s in seeds if not 0 <= s <= SEED_MAX]
    if outside:
        raise SpecError(
            f"{where}: {key}: seed {outside[0]} is outside 0 ... {SEED_MAX} (2^32 - 1), the seeds training takes"
        )
    if len(seeds) > MAX_SEEDS:
        raise SpecError(
            f"{where}: {key}: {len(seeds)} seeds is more than one experiment takes ({MAX_SEEDS}): each is a "
            "training per arm and task; split the seeds over several experiments (each with its own name)"
        )
    return tuple(seeds)


def _validate_seeds(data: dict[str, Any], seeds: tuple[int, ...], where: str) -> tuple[int, ...]:
    """The validation seeds, none by default; refused where one is also a search seed: a score on the seed
    selection picked the incumbent with is the optimistic number validation exists to replace."""
    if "validate_seeds" not in data:
        return ()
    found = _seeds(data["validate_seeds"], where, "validate_seeds")
    both = [s for s in found if s in seeds]
    if both:
        listed = ", ".join(map(str, both))
        raise SpecError(
            f"{where}: validate_seeds and seeds share seed{'s' if len(both) > 1 else ''} {listed}: a search "
            "picked its incumbent on its own seed, so a validation on a search seed repeats the score it "
            f"means to check. Use seeds no search uses, e.g. validate_seeds = {_disjoint(found, seeds)}"
        )
    return found


def _disjoint(wanted: tuple[int, ...], taken: tuple[int, ...]) -> list[int]:
    """As many seeds as `wanted`, none of them `taken`: the next ones after the search seeds."""
    start = max(taken) + 1
    return list(range(start, start + len(wanted)))


def _check_keys(table: dict[str, Any], where: str) -> None:
    for key in table:
        if key in RUNNER_OWNED:
            raise SpecError(f"{where}: {key!r} is set by the experiment runner: {RUNNER_OWNED[key]}")
        if key not in ARM_KEYS:
            allowed = ", ".join(sorted(ARM_KEYS))
            raise SpecError(
                f"{where}: unknown key {key!r}. Allowed: the experiment's own keys "
                f"({', '.join(SPEC_KEYS)}) and the options of `arbo run` with underscores: {allowed}"
            )


def _check_arm(
    arm: str, own: dict[str, Any], defaults: dict[str, Any], task_list: tuple[str, ...], seed: int, where: str
) -> RunOptions:
    """The arm's options as `arbo run` would hold them (on the first task: the task changes nothing the
    model checks but the profile, checked on each), or SpecError with a sentence per bad key."""
    given = {**defaults, **own}
    if "budget" not in given:
        raise SpecError(f"{where}: set budget = <samples per run> at the top level or in [arms.{arm}]")

    def name(key: str) -> str:
        return f"{key} (set at the top level)" if key in defaults and key not in own else key

    problems: list[str] = []
    run = None
    for part in _PARTS:
        values = {k: v for k, v in given.items() if ARM_KEYS[k] is part}
        if part is RunOptions:
            values = {"task": task_list[0], "seed": seed, **values}
        try:
            made = check(part, values, name=name, strict=True)
        except OptionsError as exc:
            problems += exc.problems
            continue
        if isinstance(made, RunOptions):
            run = made
    if problems or run is None:
        raise SpecError(f"{where}, arm {arm!r}: {' '.join(problems)}")
    for task in task_list:
        profiles = tasks.make(task).spec.profiles
        if run.profile not in profiles:
            raise SpecError(
                f"{where}, arm {arm!r}: task {task!r} has no profile {run.profile!r}; it has {', '.join(profiles)}"
            )
    return run
