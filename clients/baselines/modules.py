"""R*'s reward form: a set of modules, one function per objective, combined with inter-module weights.

The LLM writes the modules (each `name(state, action, p) -> float`, with `p` its parameters), a
`PARAMS` literal and a `WEIGHTS` literal; the file around them, and its `compute_reward` (the weighted
sum, each module a named term), is generated here, so crossover can move modules between rewards and
the alignment can change parameters and weights without any LLM call. Everything is read with `ast`:
nothing here runs the code.
"""

from __future__ import annotations

import ast
import copy
import pprint
import re
from dataclasses import dataclass, field
from typing import Any

from clients.baselines.errors import ModuleFormatError

__all__ = ["Critic", "ModularReward", "crossover", "parse_critic", "parse_modular"]

RESERVED = frozenset({"compute_reward", "PARAMS", "WEIGHTS", "METRICS", "measure", "_MODULES", "np", "math"})
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")  # matched whole: fullmatch
_BLOCK = re.compile(r"```(?:python|py)?[ \t]*\n(.*?)```", re.DOTALL)

HEADER = (
    '"""A reward in R*\'s module form: one function per objective, combined with inter-module weights."""\n'
)


@dataclass
class ModularReward:
    """The parts of a module-form reward."""

    imports: list[str] = field(default_factory=list)
    params: dict[str, dict[str, Any]] = field(default_factory=dict)
    weights: dict[str, float] = field(default_factory=dict)
    modules: dict[str, str] = field(default_factory=dict)
    """Module name -> its function's source."""
    helpers: dict[str, str] = field(default_factory=dict)
    """Other top-level definitions (functions, constants) by name, in order."""

    def code(self) -> str:
        """The whole reward file."""
        imports = ["import math", "import numpy as np"]
        imports += [line for line in self.imports if line not in imports]
        parts = [HEADER + "\n".join(imports)]
        parts.append(f"PARAMS = {pprint.pformat(self.params, sort_dicts=False, width=100)}\n")
        parts.append(f"WEIGHTS = {pprint.pformat(self.weights, sort_dicts=False, width=100)}\n")
        parts += list(self.helpers.values())
        parts += [self.modules[name] for name in self.weights]
        table = ", ".join(f"{name!r}: {name}" for name in self.weights)
        parts.append(f"_MODULES = {{{table}}}\n")
        parts.append(
            "def compute_reward(state, action):\n"
            "    terms = {\n"
            "        name: float(WEIGHTS[name]) * float(module(state, action, PARAMS[name]))\n"
            "        for name, module in _MODULES.items()\n"
            "    }\n"
            "    return float(sum(terms.values())), terms\n"
        )
        return "\n\n".join(part.rstrip() for part in parts) + "\n"

    def with_parameters(self, params: dict[str, dict[str, Any]], weights: dict[str, float]) -> ModularReward:
        return ModularReward(
            imports=list(self.imports),
            params=copy.deepcopy(params),
            weights=dict(weights),
            modules=dict(self.modules),
            helpers=dict(self.helpers),
        )


def _source(reply: str) -> str:
    found = _BLOCK.search(reply)
    return found.group(1) if found else reply


def _literal(node: ast.AST, name: str) -> Any:
    try:
        return ast.literal_eval(node)
    except (ValueError, SyntaxError, TypeError):
        raise ModuleFormatError(f"{name} must be a literal dict of numbers, written out in full") from None


def parse_modular(reply: str) -> ModularReward:
    """The module-form reward in a reply (or in a file this module generated)."""
    text = _source(reply)
    try:
        tree = ast.parse(text)
    except SyntaxError as error:
        raise ModuleFormatError(f"the code does not parse: {error.msg} at line {error.lineno}") from None
    reward = ModularReward()
    functions: dict[str, ast.FunctionDef] = {}
    for node in tree.body:
        segment = ast.get_source_segment(text, node) or ""
        if isinstance(node, ast.Import | ast.ImportFrom):
            reward.imports.append(segment)
        elif (
            isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name)
        ):
            target = node.targets[0].id
            if target == "PARAMS":
                reward.params = _literal(node.value, "PARAMS")
            elif target == "WEIGHTS":
                reward.weights = _literal(node.value, "WEIGHTS")
            elif target != "_MODULES":
                reward.helpers[target] = segment
        elif isinstance(node, ast.FunctionDef):
            if node.name != "compute_reward":
                functions[node.name] = node
                reward.helpers[node.name] = segment
        elif isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
            continue  # a docstring
        else:
            reward.helpers[f"_statement_{len(reward.helpers)}"] = segment
    if not isinstance(reward.weights, dict) or not reward.weights:
        raise ModuleFormatError("WEIGHTS must map each module's name to its weight, and name at least one")
    if not isinstance(reward.params, dict):
        raise ModuleFormatError("PARAMS must map each module's name to a dict of its parameters")
    for name, weight in reward.weights.items():
        if not isinstance(name, str) or not _NAME.fullmatch(name) or name in RESERVED:
            raise ModuleFormatError(f"module name {name!r} must be an identifier of at most 64 characters")
        if not isinstance(weight, int | float) or isinstance(weight, bool):
            raise ModuleFormatError(f"the weight of {name} must be a number")
        function = functions.get(name)
        if function is None:
            raise ModuleFormatError(
                f"WEIGHTS names the module {name!r}, but no function {name}(state, action, p) is defined"
            )
        if len(function.args.args) != 3:
            raise ModuleFormatError(f"module {name} must take exactly (state, action, p)")
        params = reward.params.setdefault(name, {})
        if not isinstance(params, dict):
            raise ModuleFormatError(f"PARAMS[{name!r}] must be a dict of the module's parameters")
        reward.modules[name] = reward.helpers.pop(name)
    reward.weights = {name: float(weight) for name, weight in reward.weights.items()}
    reward.params = {name: reward.params[name] for name in reward.weights}
    return reward


def _names_used(source: str) -> set[str]:
    return {node.id for node in ast.walk(ast.parse(source)) if isinstance(node, ast.Name)}


def crossover(receiver: ModularReward, donor: ModularReward, moved: list[str]) -> ModularReward:
    """`receiver` with the modules `moved` of `donor` inserted (replacing same-named ones), with their
    parameters, weights and the donor's helpers they use."""
    child = receiver.with_parameters(receiver.params, receiver.weights)
    for name in moved:
        child.modules[name] = donor.modules[name]
        child.params[name] = copy.deepcopy(donor.params[name])
        child.weights[name] = donor.weights[name]
        for used in sorted(_names_used(donor.modules[name])):
            if used in donor.helpers and used not in child.helpers and used not in child.modules:
                child.helpers[used] = donor.helpers[used]
    child.imports += [line for line in donor.imports if line not in child.imports]
    return child


@dataclass(frozen=True)
class Critic:
    """An LLM-written critic: metrics with a better direction, measured on one step."""

    code: str
    directions: dict[str, str]
    """Metric name -> 'lower' or 'higher' (the better direction)."""


def parse_critic(reply: str) -> Critic:
    """The critic in a reply: a METRICS literal and a measure(state, action) function."""
    text = _source(reply)
    try:
        tree = ast.parse(text)
    except SyntaxError as error:
        raise ModuleFormatError(f"the critic does not parse: {error.msg} at line {error.lineno}") from None
    metrics = None
    measure = False
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "METRICS" for t in node.targets
        ):
            metrics = _literal(node.value, "METRICS")
        if isinstance(node, ast.FunctionDef) and node.name == "measure" and len(node.args.args) == 2:
            measure = True
    if not isinstance(metrics, dict) or not metrics:
        raise ModuleFormatError("METRICS must map each metric's name to 'lower' or 'higher'")
    if any(direction not in ("lower", "higher") for direction in metrics.values()):
        raise ModuleFormatError("each METRICS direction is 'lower' or 'higher'")
    if not measure:
        raise ModuleFormatError("the critic must define measure(state, action)")
    return Critic(code=text.strip() + "\n", directions={str(k): v for k, v in metrics.items()})
