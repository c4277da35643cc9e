"""The reward contract, defined once: what a candidate file must declare and what its function returns.

The oracle calls `compute_reward(state, action)` once per environment step, with exactly two
positional arguments. So the contract is that call, not a spelling of the signature: a file is valid
when it defines a top-level `def compute_reward` (the last one, as Python binds it) that is a plain
function and accepts that call. Extra parameters with defaults (`scale=1.0`, a common way to name a
constant), `*args` and `**kwargs` accept it; a missing parameter, a third required one or a required
keyword-only one do not. An `async def` does not either: its call returns a coroutine, not a reward.
A `lambda` or any other object bound to the name is refused too, because only a `def` can be checked
before anything runs, and a file refused before training costs no sample.

Given the task's documented state fields, the check also reads every constant key the function takes
from its `state` parameter, `state["k"]` and `state.get("k", ...)`, and refuses one the task does not
document, naming the closest fields: such a file would crash at its first step (or, with `get`, quietly
read its default for ever). Only what the code says outright is judged: a key computed at run time, a
parameter rebound to something else, or `state` handed to a helper passes, as does a membership test
(`"k" in state`), which is how a reward asks for an optional field.

The MCP server's `write_candidate`, the oracle (before it starts a learner) and `tasks.check_task`
apply `check_source`; the reward worker, which may import nothing of ours, repeats `check_output`'s
rules in its own copy and checks at load time that the call binds. Standard library only: the
agent-facing server imports this module.
"""

from __future__ import annotations

import ast
import difflib
import math
import numbers
import re
from collections.abc import Collection

__all__ = [
    "MAX_TERMS",
    "REWARD_FUNCTION",
    "SIGNATURE",
    "TERM_NAME",
    "ContractViolation",
    "check_output",
    "check_source",
    "is_finite",
]

REWARD_FUNCTION = "compute_reward"
SIGNATURE = "compute_reward(state, action) -> (total, {term: value})"
TERM_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")
"""A term's name, matched whole (`fullmatch`: `$` would let a trailing newline through)."""
MAX_TERMS = 32


class ContractViolation(ValueError):
    """A reward file or its return value breaks the reward contract; the message says how to fix it."""


def check_source(code: str, filename: str = "reward.py", state_fields: Collection[str] | None = None) -> None:
    """Raise SyntaxError or ContractViolation unless `code` defines a valid compute_reward, which reads
    no constant key outside `state_fields` from its state (when they are given).

    Only `ast` reads the code: nothing is imported or run. Source the parser cannot take at all (null
    bytes, nesting deeper than its stack) is a SyntaxError too.
    """
    try:
        tree = ast.parse(code, filename=filename)
    except (RecursionError, MemoryError):
        # CPython's parser gives up on very deep nesting (a long chain of operators, nested lambdas).
        raise SyntaxError(
            "the code nests deeper than Python's parser can follow (a very long chain of operators, or "
            "expressions nested thousands deep): split it into statements with intermediate variables"
        ) from None
    except ValueError as error:
        raise SyntaxError(f"the parser refused the file ({error})") from None
    defined = [
        node
        for node in tree.body
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name == REWARD_FUNCTION
    ]
    if not defined:
        bound = any(_binds_name(node) for node in tree.body)
        how = "binds the name without a def" if bound else "has none"
        raise ContractViolation(
            f"A candidate defines a top-level function with `def {REWARD_FUNCTION}(state, action):` "
            f"returning (total, {{term: value}}); this file {how}."
        )
    function = defined[-1]
    where = f"line {function.lineno}"
    if isinstance(function, ast.AsyncFunctionDef):
        raise ContractViolation(
            f"{REWARD_FUNCTION} must be a plain function, and {where} defines it with `async def`: "
            "drop the `async`."
        )
    args = function.args
    positional = [a.arg for a in (*args.posonlyargs, *args.args)]
    required = positional[: len(positional) - len(args.defaults)]
    if len(positional) < 2 and args.vararg is None:
        raise ContractViolation(
            f"{REWARD_FUNCTION} is called as {REWARD_FUNCTION}(state, action), so it must accept two "
            f"positional arguments; {where} accepts {_count(len(positional))}: "
            f"write `def {REWARD_FUNCTION}(state, action):`."
        )
    if len(required) > 2:
        raise ContractViolation(
            f"{REWARD_FUNCTION} is called as {REWARD_FUNCTION}(state, action), with two arguments; "
            f"{where} requires {len(required)} ({', '.join(required)}): give the extra ones defaults or "
            "drop them."
        )
    keyword_only = [a.arg for a, d in zip(args.kwonlyargs, args.kw_defaults, strict=True) if d is None]
    if keyword_only:
        raise ContractViolation(
            f"{REWARD_FUNCTION} is called as {REWARD_FUNCTION}(state, action), which passes no keyword; "
            f"{where} requires the keyword-only {', '.join(keyword_only)}: give them defaults or drop them."
        )
    if state_fields is not None and positional:
        _check_state_keys(function, positional[0], frozenset(state_fields))


def _check_state_keys(function: ast.FunctionDef, state: str, fields: frozenset[str]) -> None:
    """Refuse the first constant key read from the parameter `state` that is not a documented field."""
    body = [node for statement in function.body for node in ast.walk(statement)]
    if any(_rebinds(node, state) for node in body):
        return  # `state` is rebound somewhere: what it holds at a read is not known without running it
    for node in body:
        key = _constant_key(node, state)
        if key is not None and key not in fields:
            close = difflib.get_close_matches(key, sorted(fields), n=3, cutoff=0.6)
            hint = (
                f"did you mean {' or '.join(repr(c) for c in close)}?"
                if close
                else f"its fields are {_listed(sorted(fields))}."
            )
            raise ContractViolation(
                f"state has no field {key[:60]!r} (line {node.lineno}); {hint} The fields are the ones "
                "env.py documents: fix the key."
            )


def _listed(names: list[str], most: int = 40) -> str:
    shown = ", ".join(names[:most])
    return shown if len(names) <= most else f"{shown} and {len(names) - most} more"


def _constant_key(node: ast.AST, state: str) -> str | None:
    """The key of `state["k"]` (a read) or `state.get("k", ...)`, if `node` is one with a constant key."""
    if (
        isinstance(node, ast.Subscript)
        and isinstance(node.ctx, ast.Load)
        and isinstance(node.value, ast.Name)
        and node.value.id == state
    ):
        key = node.slice
    elif (
        isinstance(node, ast.Call)
        and isinstance(node.func, ast.Attribute)
        and node.func.attr == "get"
        and isinstance(node.func.value, ast.Name)
        and node.func.value.id == state
        and node.args
    ):
        key = node.args[0]
    else:
        return None
    return key.value if isinstance(key, ast.Constant) and isinstance(key.value, str) else None


def _rebinds(node: ast.AST, name: str) -> bool:
    """True where `node` binds `name` again: an assignment, a loop or `with` target, a nested function's
    parameter, a walrus, an `except ... as`, an import or a `global`/`nonlocal`."""
    if isinstance(node, ast.Name) and node.id == name and isinstance(node.ctx, ast.Store | ast.Del):
        return True
    if isinstance(node, ast.arg) and node.arg == name:
        return True
    if isinstance(node, ast.ExceptHandler) and node.name == name:
        return True
    if isinstance(node, ast.Global | ast.Nonlocal) and name in node.names:
        return True
    if isinstance(node, ast.Import | ast.ImportFrom):
        return any((a.asname or a.name.split(".")[0]) == name for a in node.names)
    return isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef) and node.name == name


def _binds_name(node: ast.stmt) -> bool:
    targets: list[ast.expr] = []
    if isinstance(node, ast.Assign):
        targets = node.targets
    elif isinstance(node, ast.AnnAssign | ast.AugAssign):
        targets = [node.target]
    elif isinstance(node, ast.ClassDef | ast.Import | ast.ImportFrom):
        names = [node.name] if isinstance(node, ast.ClassDef) else [a.asname or a.name for a in node.names]
        return REWARD_FUNCTION in names
    return any(isinstance(t, ast.Name) and t.id == REWARD_FUNCTION for t in targets)


def _count(n: int) -> str:
    return {0: "none", 1: "only one"}.get(n, str(n))


def _real(value: object, what: str) -> float:
    # Duck-typed rather than numpy-typed, so that this module needs no numpy: numpy registers its
    # floating and integer scalars as numbers.Real, but not its bool_.
    if getattr(value, "size", None) == 1 and hasattr(value, "reshape"):
        value = value.reshape(()).item()
    if isinstance(value, bool) or type(value).__name__ == "bool_" or not isinstance(value, numbers.Real):
        raise ContractViolation(f"{what} must be a real number, got {type(value).__name__}")
    return float(value)


def check_output(value: object) -> tuple[float, dict[str, float]]:
    """Normalise compute_reward's return value to (total, terms) or raise ContractViolation.

    Non-finite numbers pass here: the oracle reports them as `nan_reward`, a failure of its own.
    """
    # Exactly a tuple, as the worker checks it on every step: a namedtuple is refused there too.
    if type(value) is not tuple or len(value) != 2:
        raise ContractViolation(f"{REWARD_FUNCTION} must return a tuple (total, terms)")
    total, terms = value
    total = _real(total, "the total reward")
    if not isinstance(terms, dict):
        raise ContractViolation(f"terms must be a dict of name -> float, got {type(terms).__name__}")
    if len(terms) > MAX_TERMS:
        raise ContractViolation(f"at most {MAX_TERMS} terms, got {len(terms)}")
    out: dict[str, float] = {}
    for name, term in terms.items():
        if not isinstance(name, str) or not TERM_NAME.fullmatch(name):
            raise ContractViolation(f"term name {name!r} must be an identifier of at most 64 characters")
        out[name] = _real(term, f"term {name!r}")
    return total, out


def is_finite(total: float, terms: dict[str, float]) -> bool:
    """True when the total and every term are finite."""
    return math.isfinite(total) and all(math.isfinite(v) for v in terms.values())
