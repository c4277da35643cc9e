"""The search workers: reused between searches, killed at the deadline, replaced after, gone at close."""

from __future__ import annotations

import os
import re
import subprocess
import time
from pathlib import Path

import anyio
import pytest
from mcp import Client

from arbo_mcp.server.fair_slots import FairSlots
from arbo_mcp.server.guard import GuardError
from arbo_mcp.server.http import TOKEN_ENV
from arbo_mcp.server.search_pool import SEARCH_SECONDS, SearchWorkers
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


# Fairness between sessions (issue 23, F12): a session waits behind its own searches first.


async def hold(slots: FairSlots, owner: str, started: list[str], release: anyio.Event) -> None:
    async with slots.slot(owner):
        started.append(owner)
        await release.wait()


@pytest.mark.anyio
async def test_a_freed_slot_goes_to_the_owner_holding_fewest_and_each_owner_keeps_its_order():
    slots = FairSlots(2)
    started: list[str] = []
    gates = {name: anyio.Event() for name in ("a1", "a2", "a3", "a4", "b1")}
    with anyio.fail_after(10):
        async with anyio.create_task_group() as tasks:
            for count, name in enumerate(("a1", "a2", "a3", "a4"), start=1):
                tasks.start_soon(hold, slots, "A", started, gates[name])
                await wait_until(lambda n=count: len(started) + slots.waiting("A") == n)
            tasks.start_soon(hold, slots, "B", started, gates["b1"])
            await wait_until(lambda: slots.waiting("B") == 1)
            assert (started, slots.held("A"), slots.waiting("A")) == (["A", "A"], 2, 2)
            gates["a1"].set()  # A's first search ends: B, holding none, goes before A's queued two
            await wait_until(lambda: len(started) == 3)
            assert started[-1] == "B"
            gates["a2"].set()
            await wait_until(lambda: len(started) == 4)
            for gate in gates.values():
                gate.set()
    assert started == ["A", "A", "B", "A", "A"]


@pytest.mark.anyio
async def test_a_cancelled_waiter_leaves_the_queue_and_a_slot_handed_to_it_is_passed_on():
    slots = FairSlots(1)
    started: list[str] = []
    scopes = {"C": anyio.CancelScope(), "D": anyio.CancelScope()}
    release = anyio.Event()

    async def cancellable(owner: str) -> None:
        with scopes[owner]:
            await hold(slots, owner, started, release)

    with anyio.fail_after(10):
        async with anyio.create_task_group() as tasks:
            async with slots.slot("A"):
                for owner in ("C", "B", "D"):
                    tasks.start_soon(
                        cancellable if owner in scopes else hold,
                        *((owner,) if owner in scopes else (slots, owner, started, release)),
                    )
                    await wait_until(lambda o=owner: slots.waiting(o) == 1)
                scopes["D"].cancel()  # D leaves the queue before its turn
                await wait_until(lambda: slots.waiting("D") == 0)
            # A's slot went to C, the longest waiting; C is cancelled before it can use it (or as it
            # starts, depending on when the event loop delivers the cancellation): B gets the slot.
            scopes["C"].cancel()
            await wait_until(lambda: "B" in started)
            release.set()
    assert started[-1] == "B"
    assert "D" not in started
    assert (slots.held("B"), slots.held("C"), slots.waiting("C"), slots.waiting("D")) == (0, 0, 0, 0)


async def wait_until(condition, step: float = 0.005) -> None:
    while not condition():
        await anyio.sleep(step)


PLAIN = re.compile("compute_reward")
HOSTILE = re.compile(r"(a|a)+$")


@pytest.mark.anyio
async def test_one_sessions_hostile_searches_do_not_delay_anothers_plain_search_beyond_one_deadline(
    workspace: Path,
):
    pool = SearchWorkers()
    refused: list[str] = []

    async def hostile() -> None:
        with pytest.raises(GuardError) as error:
            await pool.search(workspace, workspace, HOSTILE, owner="attacker")
        refused.append(str(error.value))

    with anyio.fail_after(60):
        async with anyio.create_task_group() as tasks:
            for _ in range(8):
                tasks.start_soon(hostile)
            await wait_until(lambda: pool.slots.held("attacker") == 2 and pool.slots.waiting("attacker") == 6)
            started = time.monotonic()
            scan = await pool.search(workspace, workspace, PLAIN, owner="victim")
            waited = time.monotonic() - started
    await pool.aclose()
    assert [h.path for h in scan.hits] == ["iteration_001/reward1.py"]
    # First come, first served it would wait for the attacker's eight: four deadlines on two workers.
    assert waited < pool.seconds + 1.5, waited
    assert len(refused) == 8


@pytest.mark.anyio
async def test_over_http_a_sessions_search_flood_leaves_another_sessions_search_within_one_deadline(
    tmp_path: Path,
):
    from server_fixtures import build_run, structured, wait_for_port
    from test_server_transports import SERVER, TOKEN, authed, free_port

    run = build_run(tmp_path / "run")
    (run.layout.workspace / "notes").mkdir()
    (run.layout.workspace / "notes" / "aaa.txt").write_text(("a" * 3000 + "!\n") * 50)
    port = free_port()
    server = subprocess.Popen(
        [*SERVER, "--run", str(run.root), "--http", f"127.0.0.1:{port}"],
        env={**os.environ, TOKEN_ENV: TOKEN},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    before = workers_alive()
    try:
        await wait_for_port("127.0.0.1", port)
        url = f"http://127.0.0.1:{port}/mcp"
        # Two sessions of the 2025-11-25 protocol, whose streamable HTTP has session ids (a 2026-07-28
        # client is stateless: its requests carry no session to be fair between).
        async with (
            Client(authed(url), mode="legacy") as attacker,
            Client(authed(url), mode="legacy") as victim,
        ):
            with anyio.fail_after(90):
                async with anyio.create_task_group() as tasks:
                    for _ in range(8):
                        tasks.start_soon(attacker.call_tool, "search_files", {"pattern": r"(a|a)+$"})
                    await wait_until(lambda: len(workers_alive() - before) >= 2, step=0.02)
                    started = time.monotonic()
                    found = structured(await victim.call_tool("search_files", {"pattern": "def success"}))
                    waited = time.monotonic() - started
    finally:
        server.kill()
        server.wait(timeout=10)
    assert [(m["path"], m["line"]) for m in found["matches"]] == [("env.py", 7)]
    assert waited < SEARCH_SECONDS + 2.5, waited  # first come, first served: about four deadlines
