"""Every call an agent gets wrong is answered with a sentence that says what to send, over a real client.

The SDK's own answers were pydantic's validation report for a value the schema refuses, silence for an
argument it does not know, and "Internal server error" for a prompt asked with arguments it does not
take; these tests hold the server to sentences instead.
"""

from __future__ import annotations

import re
import sys

import pytest
from mcp import Client, StdioServerParameters
from mcp.shared.exceptions import MCPError
from server_fixtures import GOOD_REWARD, error_text, structured

from arbo_mcp.server import build_server

pytestmark = pytest.mark.anyio

PYDANTIC_WORDING = ("validation error", "errors.pydantic.dev", "type=", "Input should", "Arguments\n")

SCHEMA_REFUSALS = [
    pytest.param(
        "write_candidate",
        {"index": 0, "code": GOOD_REWARD},
        "write_candidate's argument 'index' must be at least 1 (candidate number, 1 to N_max: writes "
        "reward<index>.py); got 0.",
        id="below-minimum",
    ),
    pytest.param(
        "write_candidate",
        {"code": GOOD_REWARD},
        "write_candidate needs the argument 'index' (candidate number, 1 to N_max: writes reward<index>.py).",
        id="missing",
    ),
    pytest.param(
        "list_rounds",
        {"limit": 9999},
        "list_rounds's argument 'limit' must be at most 500 (items per page); got 9999.",
        id="above-maximum",
    ),
    pytest.param(
        "get_curves",
        {"file": "iteration_001/reward1.py", "max_points": "many"},
        "get_curves's argument 'max_points' must be a whole number (most points per curve); got 'many'.",
        id="not-a-number",
    ),
    pytest.param(
        "list_candidates",
        {"failure": "crashed"},
        "list_candidates's argument 'failure' must be one of 'syntax', 'contract', 'exception', "
        "'nan_reward', 'timeout', 'memory', 'killed', 'internal', 'ok', 'any' or null; got 'crashed'.",
        id="not-an-enum-value",
    ),
    pytest.param(
        "list_candidates",
        {"fields": ["file", "failure_kind"]},
        "Every item of list_candidates's argument 'fields' must be one of 'round', 'file', 'score', "
        "'failure', 'failure_message', 'duplicate', 'code_sha', 'seconds', 'timesteps', 'trained', "
        "'cpu_seconds', 'stopped_at', 'stop_rule', 'stop_reason', 'mode', 'decision', 'branch', "
        "'commit', 'metrics', 'curves'; got 'failure_kind'.",
        id="not-an-enum-value-in-a-list",
    ),
    pytest.param(
        "commit_round",
        {"message": "x" * 600},
        "commit_round's argument 'message' must be at most 500 characters; got 600.",
        id="too-long",
    ),
    pytest.param(
        "read_file",
        {"path": "env.py", "start_line": 1.5},
        "read_file's argument 'start_line' must be a whole number (first line to return (1-based)); got 1.5.",
        id="a-fraction-for-a-whole-number",
    ),
    pytest.param(
        "get_curves",
        {"file": "iteration_001/reward1.py", "max_point": 5},
        "get_curves has no argument 'max_point' (did you mean 'max_points'?); its arguments are: file, "
        "names, max_points.",
        id="unknown-argument",
    ),
    pytest.param(
        "get_candidates",
        {},
        "There is no tool named 'get_candidates' (did you mean 'get_candidate'?); the tools are: checkout,",
        id="unknown-tool",
    ),
]


@pytest.mark.parametrize(("tool", "arguments", "sentence"), SCHEMA_REFUSALS)
async def test_a_call_the_schema_refuses_is_answered_with_a_sentence_not_pydantics_report(
    client, tool, arguments, sentence
):
    text = error_text(await client.call_tool(tool, arguments))
    assert text.startswith(sentence)
    assert not [words for words in PYDANTIC_WORDING if words in text]


async def test_an_argument_a_client_adds_of_its_own_is_ignored_as_the_sdk_ignores_it(client):
    # Gemini CLI adds `wait_for_previous` to every tool's schema and passes the model's value on.
    written = await client.call_tool(
        "write_candidate", {"index": 1, "code": GOOD_REWARD, "wait_for_previous": True}
    )
    assert structured(written)["path"] == "iteration_003/reward1.py"
    assert structured(await client.call_tool("get_round", {"wait_for_previous": False}))["round"] == 3


async def test_a_list_sent_as_json_text_is_accepted_as_the_sdk_accepts_it(client):
    rows = structured(await client.call_tool("list_candidates", {"fields": '["file"]', "round": 1}))
    assert {c["file"] for c in rows["candidates"]} == {"iteration_001/reward1.py", "iteration_001/reward2.py"}


async def test_a_refused_call_changes_nothing_and_the_next_good_call_goes_through(client, run):
    await client.call_tool("write_candidate", {"indx": 1, "code": GOOD_REWARD})
    assert not (run.layout.iteration_dir(3) / "reward1.py").exists()
    written = structured(await client.call_tool("write_candidate", {"index": 1, "code": GOOD_REWARD}))
    assert written["path"] == "iteration_003/reward1.py"


async def test_the_prompt_asked_with_an_argument_it_does_not_take_says_so(client):
    with pytest.raises(MCPError) as refused:
        await client.get_prompt("reward_design", {"round": "3"})
    assert (
        str(refused.value)
        == "The prompt 'reward_design' takes no arguments; got 'round': ask for it without it."
    )


async def test_an_unknown_prompt_names_the_one_there_is(client):
    with pytest.raises(
        MCPError, match=re.escape("There is no prompt named 'design'; this server offers 'reward_design'.")
    ):
        await client.get_prompt("design", {})


async def test_the_prompt_before_any_round_is_published_says_what_to_do(run):
    run.layout.round_json.unlink()
    async with Client(build_server(run.root)) as session:
        with pytest.raises(MCPError) as refused:
            await session.get_prompt("reward_design", {})
    message = str(refused.value)
    assert "Internal server error" not in message
    assert "call get_round, or subscribe to arbo://round/current and ask again" in message


async def test_the_prompt_with_no_arguments_still_renders_the_round(client):
    prompt = await client.get_prompt("reward_design", {})
    assert "search_mode: exploit" in prompt.messages[0].content.text


async def test_over_stdio_the_same_sentences_reach_a_client_of_the_real_server_process(run):
    server = StdioServerParameters(
        command=sys.executable, args=["-m", "arbo_mcp.server.cli", "--run", str(run.root)]
    )
    async with Client(server) as session:
        text = error_text(await session.call_tool("write_candidate", {"index": 0, "code": GOOD_REWARD}))
        assert text.startswith("write_candidate's argument 'index' must be at least 1")
        with pytest.raises(MCPError, match="takes no arguments"):
            await session.get_prompt("reward_design", {"mode": "explore"})
