"""The reward contract's static and output rules, and the dedupe hash."""

from __future__ import annotations

import numpy as np
import pytest

from oracle import code_sha
from tasks.contract import ContractViolation, check_output, check_source


@pytest.mark.parametrize(
    "source",
    [
        "def compute_reward(state, action):\n    return 0.0, {}\n",
        "def compute_reward(state, action, scale=1.0):\n    return 0.0, {}\n",
        "def compute_reward(*args):\n    return 0.0, {}\n",
    ],
)
def test_sources_that_define_the_contract_function_pass(source):
    check_source(source)


@pytest.mark.parametrize(
    ("source", "words"),
    [
        ("x = 1\n", "no top-level function compute_reward"),
        ("def compute_reward(state):\n    return 0.0, {}\n", "two positional"),
        ("def compute_reward(a, b, c):\n    return 0.0, {}\n", "two positional"),
        ("async def compute_reward(state, action):\n    return 0.0, {}\n", "not async"),
        ("def compute_reward(state, action, *, k):\n    return 0.0, {}\n", "keyword-only"),
    ],
)
def test_sources_that_break_the_contract_say_how(source, words):
    with pytest.raises(ContractViolation, match=words):
        check_source(source)


def test_a_syntax_error_is_a_syntax_error():
    with pytest.raises(SyntaxError):
        check_source("def compute_reward(state, action)\n    return 0.0, {}\n")


def test_outputs_are_normalised_to_floats():
    total, terms = check_output((np.float32(1.5), {"a": np.array([2.0]), "b": 3}))
    assert (total, terms) == (1.5, {"a": 2.0, "b": 3.0})
    assert all(type(v) is float for v in terms.values())


@pytest.mark.parametrize(
    "value", [1.0, (1.0,), (1.0, [1.0]), ("x", {}), (True, {}), (1.0, {"1a": 1.0}), (1.0, {"a": None})]
)
def test_bad_outputs_are_contract_violations(value):
    with pytest.raises(ContractViolation):
        check_output(value)


def test_the_dedupe_hash_ignores_comments_and_formatting():
    a = "def compute_reward(state, action):\n    return 0.0, {}\n"
    b = "# a comment\n\ndef compute_reward( state,action ):  # why\n\n    return (0.0, {})\n"
    assert code_sha(a) == code_sha(b)
    assert code_sha(a) != code_sha(a.replace("0.0", "1.0"))
