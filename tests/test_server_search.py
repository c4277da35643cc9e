"""The search workers: reused between searches, killed at the deadline, replaced after, gone at close."""

from __future__ import annotations

import re
from pathlib import Path

import anyio
import pytest

from arbo_mcp.server.guard import GuardError
from arbo_mcp.server.search_pool import SearchWorkers
from tests.conftest import processes_with

SCRIPT = "arbo_mcp/server/search_worker.py"


@pytest.fixture
def workspace(tmp_path: Path) -> Path:
    (tmp_path / "iteration_001").mkdir()
    (tmp_path / "iteration_001" / "reward1.py").write_text(
        "def compute_reward(state, action):\n    return 0.0, {}\n"
    )
    (tmp_path / "notes.txt").write_text(("a" * 3000 + "!\n") * 5)
    return tmp_path


def workers_alive() -> set[int]:
    return set(processes_with(SCRIPT))


@pytest.mark.anyio
async def test_one_worker_serves_search_after_search(workspace: Path):
    pool = SearchWorkers()
    before = workers_alive()
    for _ in range(3):
        scan = await pool.search(workspace, workspace, re.compile("compute_reward"))
        assert [(h.path, h.line) for h in scan.hits] == [("iteration_001/reward1.py", 1)]
    assert len(workers_alive() - before) == 1
    await pool.aclose()
    assert workers_alive() - before == set()


@pytest.mark.anyio
async def test_a_search_past_its_deadline_is_refused_its_worker_killed_and_the_next_search_served(
    workspace: Path,
):
    pool = SearchWorkers(seconds=1.0)
    before = workers_alive()
    with anyio.fail_after(20):
        with pytest.raises(GuardError, match=r"stopped after 1 s in notes.txt: the pattern '\(a\|a\)\+\$'"):
            await pool.search(workspace, workspace, re.compile(r"(a|a)+$"))
        assert workers_alive() - before == set()  # its CPU stopped with it
        scan = await pool.search(workspace, workspace / "iteration_001", re.compile("return"))
    assert [h.line for h in scan.hits] == [2]
    await pool.aclose()


@pytest.mark.anyio
async def test_hard_linked_files_are_left_out_of_a_search(workspace: Path, tmp_path_factory):
    outside = tmp_path_factory.mktemp("host") / "journal.jsonl"
    outside.write_text('{"event":"round_opened"}\n')
    (workspace / "linked.txt").hardlink_to(outside)
    pool = SearchWorkers()
    scan = await pool.search(workspace, workspace, re.compile("round_opened"))
    await pool.aclose()
    assert scan.hits == []
    assert scan.skipped == 1
