"""The reward contract: one table of files and one of return values, each judged the same way by every
place that applies the contract (the definition itself, write_candidate over a real MCP client, the oracle
before training, the reward worker at load time and per call), and the dedupe hash."""

from __future__ import annotations

import importlib.util
import math
import re
import time
from collections import namedtuple

import numpy as np
import pytest
from server_fixtures import error_text, structured

import oracle
import tasks.contract
from arbo_mcp.server import files
from arbo_mcp.server.guard import GuardError
from arbo_mcp.workspace import reward_contract
from arbo_mcp.workspace.reward_contract import ContractViolation, check_output, check_source
from oracle import code_sha
from tests.conftest import ROOT, jobs_of


def _worker():
    # The worker is run by path in the sandbox and imports nothing of ours; loaded here the same way.
    spec = importlib.util.spec_from_file_location("reward_worker", ROOT / "oracle" / "reward_worker.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


WORKER = _worker()
RETURN = "    return 0.0, {}\n"

# Valid: the oracle calls compute_reward(state, action), and each of these accepts that call.
VALID = [
    pytest.param("def compute_reward(state, action):\n" + RETURN, id="state-action"),
    pytest.param("def compute_reward(s, a):\n" + RETURN, id="any-names"),
    pytest.param("def compute_reward(state, action, scale=1.0):\n" + RETURN, id="extra-with-default"),
    pytest.param("def compute_reward(*args):\n" + RETURN, id="star-args"),
    pytest.param("def compute_reward(state, *rest):\n" + RETURN, id="state-and-star-rest"),
    pytest.param("def compute_reward(s, a, /, *, scale=1.0):\n" + RETURN, id="keyword-only-with-default"),
    pytest.param("def compute_reward(state, action, **extra):\n" + RETURN, id="star-star-kwargs"),
    pytest.param(
        "def compute_reward(state):\n" + RETURN + "\n\ndef compute_reward(state, action):\n" + RETURN,
        id="the-last-def-is-the-one-python-binds",
    ),
]

# Invalid, with the words of the refusal: each says what to write instead.
INVALID = [
    pytest.param("x = 1\n", "this file has none", id="no-function"),
    pytest.param("def reward(state, action):\n" + RETURN, "this file has none", id="another-name"),
    pytest.param(
        "compute_reward = lambda state, action: (0.0, {})\n", "binds the name without a def", id="lambda"
    ),
    pytest.param(
        "class C:\n    def compute_reward(self, state, action):\n        return 0.0, {}\n",
        "this file has none",
        id="a-method-is-not-top-level",
    ),
    pytest.param(
        "if True:\n    def compute_reward(state, action):\n        return 0.0, {}\n",
        "this file has none",
        id="a-def-under-if-is-not-top-level",
    ),
    pytest.param("def compute_reward():\n" + RETURN, "accepts none", id="no-parameters"),
    pytest.param("def compute_reward(state):\n" + RETURN, "accepts only one", id="one-parameter"),
    pytest.param(
        "def compute_reward(state, action, extra):\n" + RETURN,
        "requires 3 (state, action, extra)",
        id="three",
    ),
    pytest.param(
        "def compute_reward(state, action, *, scale):\n" + RETURN,
        "requires the keyword-only scale",
        id="required-keyword-only",
    ),
    pytest.param("async def compute_reward(state, action):\n" + RETURN, "drop the `async`", id="async"),
    pytest.param(
        "def compute_reward(state, action):\n" + RETURN + "\n\ndef compute_reward(state):\n" + RETURN,
        "accepts only one",
        id="a-later-def-replaces-a-good-one",
    ),
]

SYNTAX = [
    pytest.param("def compute_reward(state, action)\n" + RETURN, 1, id="missing-colon"),
    pytest.param("import numpy as np\n\ndef compute_reward(:\n" + RETURN, 3, id="broken-parameters"),
]


@pytest.mark.parametrize("source", VALID)
def test_a_file_whose_compute_reward_accepts_the_oracles_call_is_valid(source):
    check_source(source)
    files.check_candidate(source)


@pytest.mark.parametrize(("source", "words"), INVALID)
def test_a_file_that_breaks_the_contract_is_refused_with_what_to_write_instead(source, words):
    with pytest.raises(ContractViolation, match=re.escape(words)) as refused:
        check_source(source)
    with pytest.raises(GuardError) as guarded:
        files.check_candidate(source)
    assert str(guarded.value) == f"{refused.value} Then write it again."


@pytest.mark.parametrize(("source", "line"), SYNTAX)
def test_a_syntax_error_is_refused_with_its_line(source, line):
    with pytest.raises(SyntaxError) as error:
        check_source(source)
    assert error.value.lineno == line
    with pytest.raises(GuardError, match=f"valid Python; line {line}: "):
        files.check_candidate(source)


@pytest.mark.parametrize("source", ["\0", "(" * 300 + ")" * 300, "-" * 200_000 + "1"])
def test_source_the_parser_cannot_take_is_a_syntax_error_not_a_crash(source):
    with pytest.raises(SyntaxError):
        check_source(source)


def test_the_tasks_apply_the_same_definition():
    assert tasks.contract.check_source is reward_contract.check_source
    assert tasks.contract.check_output is reward_contract.check_output


FIELDS = ("lane_queue", "lane_wait", "lane_mask", "phase")
KEYS_READ = "def compute_reward(state, action):\n    {body}\n    return 0.0, {{}}\n"

# A constant key the task does not document is refused, with the closest fields.
UNKNOWN_KEYS = [
    pytest.param('q = state["lane_queu"]', "lane_queu", "did you mean 'lane_queue'?", id="subscript"),
    pytest.param('q = state.get("lane_wiat", 0)', "lane_wiat", "did you mean 'lane_wait'", id="get"),
    pytest.param(
        'q = [state["lane_mask"], state["lan_mask"]]', "lan_mask", "'lane_mask'", id="second-read-of-two"
    ),
    pytest.param(
        "def inner():\n        return state['phse']\n    q = inner()",
        "phse",
        "'phase'",
        id="inside-a-closure",
    ),
    pytest.param('q = state["speed"]', "speed", "its fields are lane_mask, lane_queue", id="nothing-close"),
]

# What the check cannot judge without running the code passes: the oracle finds it at the first step.
DYNAMIC_KEYS = [
    pytest.param('name = "lane_queu"\n    q = state[name]', id="computed-key"),
    pytest.param('q = state[f"lane_{0}"]', id="f-string"),
    pytest.param('state = {"other": 1}\n    q = state["other"]', id="parameter-rebound"),
    pytest.param('if "lane_speed" in state:\n        q = 1', id="membership-test"),
    pytest.param('state["scratch"] = 1.0', id="a-write-is-no-read"),
    pytest.param("q = helper(state)", id="handed-to-a-helper"),
]


@pytest.mark.parametrize(("body", "key", "words"), UNKNOWN_KEYS)
def test_a_constant_state_key_the_task_does_not_document_is_refused_with_the_closest_fields(body, key, words):
    source = KEYS_READ.format(body=body)
    with pytest.raises(ContractViolation) as refused:
        check_source(source, state_fields=FIELDS)
    assert str(refused.value).startswith(f"state has no field {key!r}")
    assert words in str(refused.value)
    check_source(source)  # without the task's fields there is nothing to check against


@pytest.mark.parametrize("body", DYNAMIC_KEYS)
def test_a_key_the_code_does_not_spell_out_passes(body):
    check_source(KEYS_READ.format(body=body), state_fields=FIELDS)


def test_the_state_parameter_is_whatever_the_function_names_first():
    source = 'def compute_reward(obs, action):\n    return obs["lane_queu"].sum(), {"q": state["x"]}\n'
    with pytest.raises(ContractViolation, match="'lane_queu'"):
        check_source(source, state_fields=FIELDS)


def test_documented_keys_pass_and_a_refusal_over_the_guard_says_to_write_again():
    good = KEYS_READ.format(body='q = state["lane_queue"] + state.get("lane_wait")')
    check_source(good, state_fields=FIELDS)
    files.check_candidate(good, FIELDS)
    with pytest.raises(GuardError, match=r"did you mean 'lane_queue'\? .* Then write it again\.$"):
        files.check_candidate(KEYS_READ.format(body='q = state["lane_queu"]'), FIELDS)


def test_every_reference_and_sparse_reward_reads_only_its_tasks_documented_fields():
    import tasks as registry

    for task_id in registry.registered():
        task = registry.make(task_id)
        fields = [f.name for f in task.spec.state]
        for path in (registry.reference_reward_file(task), registry.sparse_reward_file(task)):
            if path is not None:
                check_source(path.read_text(), filename=path.name, state_fields=fields)


@pytest.mark.anyio
async def test_write_candidate_refuses_a_misspelt_state_field_of_the_runs_task(client):
    code = 'def compute_reward(state, action):\n    return -float(state["fingertip_pz"][0]), {}\n'
    refused = error_text(await client.call_tool("write_candidate", {"index": 1, "code": code}))
    assert "state has no field 'fingertip_pz'" in refused
    assert "did you mean 'fingertip_pos'" in refused


@pytest.mark.anyio
async def test_write_candidate_gives_every_file_the_same_verdict_over_a_real_mcp_client(client):
    for param in VALID:
        written = structured(await client.call_tool("write_candidate", {"index": 1, "code": param.values[0]}))
        assert written["path"] == "iteration_003/reward1.py", param.id
    for param in INVALID:
        source, _ = param.values
        with pytest.raises(ContractViolation) as expected:
            check_source(source)
        refused = await client.call_tool("write_candidate", {"index": 2, "code": source})
        assert str(expected.value) in error_text(refused), param.id


@pytest.mark.parametrize(("source", "words"), INVALID)
def test_the_oracle_refuses_a_broken_file_as_contract_without_training(source, words):
    started = time.monotonic()
    [job] = jobs_of("reacher", [("iteration_001/reward1.py", source)])
    result = oracle.evaluate(job)
    assert result.score is None
    assert result.error.kind == "contract"
    assert words in result.error.message
    assert result.timesteps == 0
    assert time.monotonic() - started < 5, "a refused file must not start a learner"


@pytest.mark.parametrize(("source", "line"), SYNTAX)
def test_the_oracle_names_a_syntax_error_with_its_file_and_line(source, line):
    [job] = jobs_of("reacher", [("iteration_002/reward3.py", source)])
    result = oracle.evaluate(job)
    assert result.error.kind == "syntax"
    assert f"(iteration_002/reward3.py, line {line})" in result.error.message


@pytest.mark.parametrize("source", VALID)
def test_the_reward_worker_loads_every_valid_file_and_calls_it_as_the_oracle_does(source):
    fn = WORKER.load(source, "reward1.py")
    total, values, names, _ = WORKER.check_output(fn({"x": np.zeros(2)}, np.zeros(3)), None, None)
    assert (total, values, names) == (0.0, [], [])


# Return values: valid ones normalise to (total, {name: float}); invalid ones are `contract` failures.
GOOD_OUTPUTS = [
    pytest.param((1.5, {"a": 2.0}), (1.5, {"a": 2.0}), id="floats"),
    pytest.param((np.float32(1.5), {"a": np.array([2.0]), "b": 3}), (1.5, {"a": 2.0, "b": 3.0}), id="numpy"),
    pytest.param((np.int64(2), {}), (2.0, {}), id="numpy-int-no-terms"),
    pytest.param((float("nan"), {"a": 1.0}), None, id="nan-passes-here-and-is-named-nan_reward"),
]

BAD_OUTPUTS = [
    pytest.param(1.0, "tuple (total, terms)", id="a-bare-number"),
    pytest.param((1.0,), "tuple (total, terms)", id="a-one-tuple"),
    pytest.param([1.0, {}], "tuple (total, terms)", id="a-list"),
    pytest.param(namedtuple("Reward", "total terms")(1.0, {}), "tuple (total, terms)", id="a-tuple-subclass"),
    pytest.param((1.0, [1.0]), "dict of name", id="terms-a-list"),
    pytest.param(("x", {}), "real number", id="a-string-total"),
    pytest.param((True, {}), "real number", id="a-bool-total"),
    pytest.param((np.bool_(True), {}), "real number", id="a-numpy-bool-total"),
    pytest.param((np.zeros(2), {}), "real number", id="an-array-total"),
    pytest.param((1.0, {"1a": 1.0}), "identifier", id="a-term-name-not-an-identifier"),
    pytest.param((1.0, {"a b": 1.0}), "identifier", id="a-term-name-with-a-space"),
    pytest.param((1.0, {"a\n": 1.0}), "identifier", id="a-term-name-ending-in-a-newline"),
    pytest.param((1.0, {"a": None}), "real number", id="a-none-term"),
    pytest.param((1.0, {f"t{i}": 0.0 for i in range(33)}), "at most 32 terms", id="too-many-terms"),
]


@pytest.mark.parametrize(("value", "normalised"), GOOD_OUTPUTS)
def test_a_valid_return_value_normalises_to_floats_in_both_copies_of_the_rules(value, normalised):
    total, terms = check_output(value)
    worker_total, values, names, _ = WORKER.check_output(value, None, None)
    assert all(type(v) is float for v in [total, *terms.values(), worker_total, *values])
    assert dict(zip(names, values, strict=True)) == terms
    if normalised is None:
        assert math.isnan(total)
        assert math.isnan(worker_total)
    else:
        assert (total, terms) == normalised
        assert worker_total == total


@pytest.mark.parametrize(("value", "words"), BAD_OUTPUTS)
def test_a_bad_return_value_is_refused_by_both_copies_of_the_rules(value, words):
    with pytest.raises(ContractViolation, match=re.escape(words)):
        check_output(value)
    with pytest.raises(WORKER.Failure, match=re.escape(words)) as failure:
        WORKER.check_output(value, None, None)
    assert failure.value.kind == "contract"


def test_the_worker_refuses_term_names_that_change_between_calls():
    _, _, names, expected = WORKER.check_output((0.0, {"a": 1.0}), None, None)
    with pytest.raises(WORKER.Failure, match="same on every call"):
        WORKER.check_output((0.0, {"b": 1.0}), names, expected)


def test_the_dedupe_hash_ignores_comments_and_formatting():
    a = "def compute_reward(state, action):\n    return 0.0, {}\n"
    b = "# a comment\n\ndef compute_reward( state,action ):  # why\n\n    return (0.0, {})\n"
    assert code_sha(a) == code_sha(b)
    assert code_sha(a) != code_sha(a.replace("0.0", "1.0"))
