"""Every refusal of the guard reaches the client as a tool error that says what is allowed."""

from __future__ import annotations

import os

import pytest
from server_fixtures import GOOD_REWARD, error_text, structured

from arbo_mcp.workspace import write_round

pytestmark = pytest.mark.anyio


REFUSALS = [
    pytest.param("read_file", {"path": "../run.toml"}, "without '..'", id="read-dotdot"),
    pytest.param("read_file", {"path": "/etc/passwd"}, "relative to the workspace root", id="read-absolute"),
    pytest.param("read_file", {"path": ".git/config"}, "get_lineage and diff", id="read-git"),
    pytest.param("read_file", {"path": "host/observations.jsonl"}, "trusted side", id="read-host"),
    pytest.param("read_file", {"path": "-rf"}, "other than '-'", id="read-dash"),
    pytest.param("read_file", {"path": "nothing.py"}, "files that exist", id="read-missing"),
    pytest.param("read_file", {"path": "iteration_001"}, "list_files(under=", id="read-folder"),
    pytest.param("read_file", {"path": "env.py", "start_line": 5, "end_line": 2}, "1-based", id="read-range"),
    pytest.param("search_files", {"pattern": "(a+)+"}, "repeated group", id="search-backtracking"),
    pytest.param("search_files", {"pattern": "("}, "valid Python regular", id="search-invalid"),
    pytest.param("search_files", {"pattern": "x", "under": "../"}, "without '..'", id="search-dotdot"),
    pytest.param("list_rounds", {"cursor": "x1"}, "next_cursor", id="bad-cursor"),
    pytest.param("diff", {"base": "--output=/tmp/x"}, "commit hash", id="diff-option"),
    pytest.param("diff", {"base": "main", "head": "HEAD~1"}, "commit hash", id="diff-ref-expression"),
    pytest.param("diff", {"base": "deadbeef"}, "exist", id="diff-unknown-commit"),
    pytest.param(
        "checkout", {"branch": "feature/x"}, "'main' or 'explore/<name>'", id="checkout-other-branch"
    ),
    pytest.param("checkout", {"branch": "explore/-x"}, "'main' or 'explore/<name>'", id="checkout-dash"),
    pytest.param(
        "checkout", {"branch": "explore/Bad Name"}, "'main' or 'explore/<name>'", id="checkout-bad-name"
    ),
    pytest.param("merge", {"branch": "explore/none"}, "there is no branch", id="merge-missing"),
    pytest.param("merge", {"branch": "explore/first"}, "check out main", id="merge-off-main"),
    pytest.param(
        "write_candidate", {"index": 4, "code": GOOD_REWARD}, "from 1 to N_max=3", id="index-beyond-n-max"
    ),
    pytest.param(
        "write_candidate", {"index": 1, "code": "x" * 70_000}, "at most 65,536 bytes", id="oversized"
    ),
    pytest.param("write_candidate", {"index": 1, "code": "   \n"}, "blank", id="blank"),
    pytest.param(
        "write_candidate", {"index": 1, "code": "def compute_reward(:"}, "valid Python", id="syntax"
    ),
    pytest.param(
        "write_candidate",
        {"index": 1, "code": "def reward(state, action):\n    return 0.0, {}\n"},
        "compute_reward(state, action)",
        id="no-reward-function",
    ),
    pytest.param(
        "write_candidate",
        {"index": 1, "code": "def compute_reward(state):\n    return 0.0, {}\n"},
        "must accept two positional arguments",
        id="wrong-signature",
    ),
    pytest.param("write_analysis", {"text": "x" * 40_000}, "at most 32,768 bytes", id="analysis-oversized"),
    pytest.param(
        "get_curves", {"file": "iteration_001/reward1.py", "max_points": 1}, "max_points", id="max-points"
    ),
]


@pytest.mark.parametrize(("tool", "arguments", "allowed"), REFUSALS)
async def test_a_refused_call_is_a_tool_error_saying_what_is_allowed(client, tool, arguments, allowed):
    assert allowed in error_text(await client.call_tool(tool, arguments))


async def test_a_read_through_a_symlink_out_of_the_workspace_is_refused(client, run, tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("s3cr3t-value")
    os.symlink(secret, run.layout.workspace / "leak.txt")
    refused = await client.call_tool("read_file", {"path": "leak.txt"})
    assert "symbolic link that leads outside" in error_text(refused)
    found = structured(await client.call_tool("search_files", {"pattern": "s3cr3t"}))
    assert found["matches"] == []


async def test_a_write_through_a_symlinked_round_folder_is_refused_and_writes_nothing(client, run, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    os.symlink(outside, run.layout.iteration_dir(3))
    refused = await client.call_tool("write_candidate", {"index": 1, "code": GOOD_REWARD})
    assert "never through a symbolic link" in error_text(refused)
    assert list(outside.iterdir()) == []


async def test_a_write_through_a_symlinked_analysis_file_is_refused(client, run, tmp_path):
    target = tmp_path / "elsewhere.md"
    target.write_text("keep")
    run.layout.analysis_md.unlink(missing_ok=True)
    os.symlink(target, run.layout.analysis_md)
    refused = await client.call_tool("write_analysis", {"text": "overwrite"})
    assert "Writes go only to files directly inside this round's candidate folder" in error_text(refused)
    assert target.read_text() == "keep"


async def test_writes_are_refused_while_the_host_evaluates(client, run):
    write_round(run.layout, run.round().model_copy(update={"state": "evaluating"}))
    for tool, arguments in [
        ("write_candidate", {"index": 1, "code": GOOD_REWARD}),
        ("write_analysis", {"text": "notes"}),
        ("checkout", {"branch": "main"}),
        ("commit_round", {}),
    ]:
        assert "only while a round is proposing" in error_text(await client.call_tool(tool, arguments))


async def test_a_round_filter_beyond_the_recorded_rounds_is_refused(client):
    refused = await client.call_tool("list_candidates", {"round": 7})
    assert "Round ids are whole numbers from 1 to 2" in error_text(refused)
