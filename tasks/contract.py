"""The reward contract's rules, checked statically (on source) and on a returned value.

The oracle's reward worker applies the same output rules in its own copy (it may import nothing of
ours); tests drive both with the same hostile inputs.
"""

from __future__ import annotations

import ast
import math
import numbers
import re

import numpy as np

TERM_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,63}$")
MAX_TERMS = 32


class ContractViolation(ValueError):
    """A reward file or its return value breaks the reward contract."""


def check_source(code: str, filename: str = "reward.py") -> None:
    """Raise SyntaxError or ContractViolation unless `code` defines compute_reward(state, action)."""
    tree = ast.parse(code, filename=filename)
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name == "compute_reward":
            if isinstance(node, ast.AsyncFunctionDef):
                raise ContractViolation("compute_reward must be a plain function, not async")
            args = node.args
            positional = [*args.posonlyargs, *args.args]
            required = len(positional) - len(args.defaults)
            if required > 2 or (len(positional) < 2 and args.vararg is None):
                raise ContractViolation(
                    "compute_reward must take exactly two positional arguments: (state, action)"
                )
            if any(d is None for d in args.kw_defaults):
                raise ContractViolation("compute_reward may not have required keyword-only arguments")
            return
    raise ContractViolation("the file defines no top-level function compute_reward(state, action)")


def _real(value: object, what: str) -> float:
    if isinstance(value, np.ndarray) and value.size == 1:
        value = value.reshape(()).item()
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real | np.floating | np.integer):
        raise ContractViolation(f"{what} must be a real number, got {type(value).__name__}")
    return float(value)


def check_output(value: object) -> tuple[float, dict[str, float]]:
    """Normalise compute_reward's return value to (total, terms) or raise ContractViolation.

    Non-finite numbers pass here: the oracle reports them as `nan_reward`, a failure of its own.
    """
    if not isinstance(value, tuple) or len(value) != 2:
        raise ContractViolation("compute_reward must return a tuple (total, terms)")
    total, terms = value
    total = _real(total, "the total reward")
    if not isinstance(terms, dict):
        raise ContractViolation(f"terms must be a dict of name -> float, got {type(terms).__name__}")
    if len(terms) > MAX_TERMS:
        raise ContractViolation(f"at most {MAX_TERMS} terms, got {len(terms)}")
    out: dict[str, float] = {}
    for name, term in terms.items():
        if not isinstance(name, str) or not TERM_NAME.match(name):
            raise ContractViolation(f"term name {name!r} must be an identifier of at most 64 characters")
        out[name] = _real(term, f"term {name!r}")
    return total, out


def is_finite(total: float, terms: dict[str, float]) -> bool:
    return math.isfinite(total) and all(math.isfinite(v) for v in terms.values())
