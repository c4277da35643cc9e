"""Every answer has a byte cap whose refusal says how to ask for less (issue 23, F11), over a real client."""

from __future__ import annotations

import re

import pytest
from ablation_fixtures import variant_run
from mcp import Client
from mcp.shared.exceptions import MCPError
from server_fixtures import error_text, structured
from test_retrieval import add_round

from arbo_mcp.server import build_server
from arbo_mcp.server.answer_cap import HOW_TO_ASK_FOR_LESS, MAX_ANSWER_BYTES, refusal
from arbo_mcp.workspace.variants import HISTORIES, SCHEDULES, Variant

pytestmark = pytest.mark.anyio

SMALL_ANSWERS = {
    "checkout",
    "merge",
    "write_candidate",
    "write_analysis",
    "commit_round",
    "wait_for_next_round",
}
"""Tools whose answer is a few fixed fields whatever the workspace holds."""


def large_reward(n: int) -> str:
    """A valid candidate of about 60 KB: one term, and a long table of constants."""
    table = ", ".join(f"{(n * 7919 + i) % 1000 / 1000:.3f}" for i in range(9000))
    return (
        f"WEIGHTS = [{table}]\n\n\ndef compute_reward(state, action):\n"
        f"    total = -{n} * float(WEIGHTS[0])\n    return total, {{'w': total}}\n"
    )


def test_every_tool_whose_answer_can_grow_says_how_to_ask_for_less():
    served = set().union(*(Variant(h, s).tools for h in HISTORIES for s in SCHEDULES))
    assert served - SMALL_ANSWERS == set(HOW_TO_ASK_FOR_LESS)


def test_the_refusal_proposes_a_value_that_fits_where_one_number_sets_the_size():
    text = refusal("retrieve_history", {"k": 20}, size=4 * MAX_ANSWER_BYTES)
    assert text.startswith("retrieve_history's answer would be 4.0 MB, over the 1 MB one answer may hold:")
    assert "a smaller `k` (k=4 would fit)" in text
    assert "(limit=" in refusal("list_candidates", {}, size=2 * MAX_ANSWER_BYTES)  # from the default 50
    assert "would fit" not in refusal("get_candidate", {"file": "x"}, size=2 * MAX_ANSWER_BYTES)


async def test_twenty_large_retrieved_candidates_are_refused_and_the_proposed_k_answers(tmp_path):
    run = variant_run(tmp_path / "run", "retrieval-embed")
    for n in range(20):
        add_round(run, large_reward(n), 0.1 + n / 100, f"# Round notes {n}\n\n" + "A long note. " * 2300)
    async with Client(build_server(run.root)) as client:
        text = error_text(await client.call_tool("retrieve_history", {"query": "weights table", "k": 20}))
        assert "over the 1 MB one answer may hold: ask for fewer observations with a smaller `k`" in text
        fits = int(re.search(r"\(k=(\d+) would fit\)", text)[1])
        assert 1 <= fits < 20
        found = structured(await client.call_tool("retrieve_history", {"query": "weights table", "k": fits}))
    assert len(found["observations"]) == fits


async def test_a_read_that_escapes_past_the_cap_is_refused_with_a_shorter_line_range(tmp_path):
    run = variant_run(tmp_path / "run")
    (run.layout.workspace / "quotes.txt").write_text(
        ('"' * 127 + "\n") * 2000
    )  # 256 KB that JSON doubles twice
    async with Client(build_server(run.root)) as client:
        text = error_text(await client.call_tool("read_file", {"path": "quotes.txt"}))
        assert "read_file's answer would be" in text
        assert "ask for a shorter line range with `start_line` and `end_line`" in text
        part = structured(await client.call_tool("read_file", {"path": "quotes.txt", "end_line": 500}))
    assert part["end_line"] == 500


async def test_a_resource_past_the_cap_is_refused_with_the_tools_that_read_it_in_parts(tmp_path):
    run = variant_run(tmp_path / "run")
    lines = run.layout.mirror.read_text().splitlines(keepends=True)
    run.layout.mirror.write_text("".join(lines) + lines[0] * (MAX_ANSWER_BYTES // len(lines[0]) + 1))
    async with Client(build_server(run.root)) as client:
        with pytest.raises(
            MCPError, match=re.escape("read .arbo_history/observations.jsonl with read_file line ranges")
        ):
            await client.read_resource("arbo://observations")
