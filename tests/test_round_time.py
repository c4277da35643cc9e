"""A sense of time: get_round's budget left, progress and end of the run; the host's progress writes into
round.json; the steering text true of the run; the warning for a budget that never exploits."""

from __future__ import annotations

import pytest
from ablation_fixtures import variant_run
from mcp import Client
from server_fixtures import structured

from arbo_mcp.host.budget_warning import never_exploits
from arbo_mcp.host.round_progress import RoundProgress
from arbo_mcp.host.schedule import ScheduleConfig
from arbo_mcp.server import build_server
from arbo_mcp.workspace import CandidateProgress, read_round, write_round
from arbo_mcp.workspace.prompts import Incumbent, schedule_plan, steering_prompt

BOOTSTRAP = "0b5c1e9d7a41f2c3b4a5968778695a4b3c2d1e0f"


async def get_round(run) -> dict:
    async with Client(build_server(run.root)) as client:
        return structured(await client.call_tool("get_round", {}))


@pytest.mark.anyio
async def test_get_round_says_what_is_left_of_the_budget_and_whether_the_run_is_over(tmp_path):
    run = variant_run(tmp_path / "run")
    proposing = await get_round(run)
    assert (proposing["samples_left"], proposing["rounds_left"], proposing["finished"]) == (18, 8, False)
    done = read_round(run.layout).model_copy(update={"state": "done", "attempts_used": 3, "samples_used": 5})
    write_round(run.layout, done)
    over = await get_round(run)
    assert (over["state"], over["finished"], over["rounds_left"], over["samples_left"]) == (
        "done",
        True,
        0,
        15,
    )


@pytest.mark.anyio
async def test_the_samples_left_bound_the_rounds_left(tmp_path):
    run = variant_run(tmp_path / "run")
    write_round(run.layout, read_round(run.layout).model_copy(update={"samples_used": 18}))
    assert (await get_round(run))["rounds_left"] == 2


@pytest.mark.anyio
@pytest.mark.parametrize(
    ("history", "last"),
    [("full", "summary"), ("no-belief", "summary"), ("no-observations", "line"), ("retrieval-ga", None)],
)
async def test_last_round_is_there_wherever_the_history_allows_and_out_of_the_schema_where_not(
    tmp_path, history, last
):
    run = variant_run(tmp_path / "run", history)
    async with Client(build_server(run.root)) as client:
        (tool,) = [t for t in (await client.list_tools()).tools if t.name == "get_round"]
        answer = structured(await client.call_tool("get_round", {}))
    assert ("last_round" in tool.output_schema["properties"]) == (last is not None)
    if last is None:
        assert "last_round" not in answer
    elif last == "summary":
        assert answer["last_round"] == {
            "round": 2,
            "mode": "explore",
            "decision": "no_commit",
            "best_score": None,
            "candidates": [],
        }
    else:
        assert answer["last_round"]["round"] == 2
        assert answer["last_round"]["decision"] == "no_commit"


@pytest.mark.anyio
async def test_the_summary_of_a_scored_round_names_each_candidate_its_score_and_failure(tmp_path):
    run = variant_run(tmp_path / "run")
    log_lines = run.layout.mirror.read_text().splitlines()
    run.layout.mirror.write_text(log_lines[0] + "\n")  # the log as it stood after round 1
    last = (await get_round(run))["last_round"]
    assert (last["round"], last["decision"], last["best_score"]) == (1, "accepted", 0.5)
    assert last["candidates"] == [
        {"file": "iteration_001/reward1.py", "score": 0.5, "failure": None, "stopped_at": None},
        {"file": "iteration_001/reward2.py", "score": None, "failure": "exception", "stopped_at": None},
    ]


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_progress_is_written_into_round_json_at_once_then_at_most_every_few_seconds(tmp_path):
    run = variant_run(tmp_path / "run")
    evaluating = read_round(run.layout).model_copy(update={"state": "evaluating"})
    files = ["iteration_003/reward1.py", "iteration_003/reward2.py"]
    seen: list[tuple[str, int, int]] = []
    clock = Clock()
    with RoundProgress(
        run.layout, evaluating, files, 1000, also=lambda *a: seen.append(a), min_seconds=3, clock=clock
    ) as progress:
        progress(files[0], 100, 1000)
        assert read_round(run.layout).progress == [
            CandidateProgress(file=files[0], done=100, total=1000),
            CandidateProgress(file=files[1], done=0, total=1000),
        ]
        clock.now = 1.0
        progress(files[1], 200, 1000)  # within the interval: kept, not written
        assert read_round(run.layout).progress[1].done == 0
        clock.now = 3.5
        progress(files[0], 300, 1000)
        assert [p.done for p in read_round(run.layout).progress] == [300, 200]
        clock.now = 3.6
        progress(files[0], 1000, 1000)
        progress(files[1], 1000, 1000)  # the last one: written however soon
        assert [p.done for p in read_round(run.layout).progress] == [1000, 1000]
        assert read_round(run.layout).state == "evaluating"
    assert len(seen) == 5  # the CLI's bars hear of every call
    run.publish_next_round()
    clock.now = 100
    progress(files[0], 5, 1000)  # a late call after the block writes nothing over the next round
    assert read_round(run.layout).progress == []


@pytest.mark.anyio
async def test_get_round_shows_the_training_progress_the_host_wrote(tmp_path):
    run = variant_run(tmp_path / "run")
    evaluating = read_round(run.layout).model_copy(update={"state": "evaluating"})
    with RoundProgress(run.layout, evaluating, ["iteration_003/reward1.py"], 2048) as progress:
        progress("iteration_003/reward1.py", 512, 2048)
    shown = await get_round(run)
    assert shown["state"] == "evaluating"
    assert shown["progress"] == [{"file": "iteration_003/reward1.py", "done": 512, "total": 2048}]


def test_the_steering_text_says_whether_there_is_an_incumbent_and_what_the_schedule_does():
    plan = schedule_plan(ScheduleConfig(), 1, 3)
    first = steering_prompt("explore", bootstrap_sha=BOOTSTRAP, incumbent=None, plan=plan)
    assert "No round has been accepted yet: there is no incumbent" in first
    assert "explores for the first 5 rounds" in first
    assert "the search ends by round 3, before the schedule would exploit" in first
    incumbent = Incumbent(file="iteration_002/reward1.py", score=0.75, commit="c" * 40)
    later = steering_prompt(
        "exploit",
        bootstrap_sha=BOOTSTRAP,
        incumbent=incumbent,
        plan=schedule_plan(ScheduleConfig(n0=2), 4, 6),
    )
    assert f"The incumbent is `iteration_002/reward1.py` (score 0.75), committed at `{'c' * 40}`" in later
    assert "This is round 4; the budget leaves at most 6 rounds, this one included." in later
    assert "before the schedule would exploit" not in later
    assert "every round to explore" in schedule_plan(ScheduleConfig(kind="explore-only"), 1, 2)
    unsaid = steering_prompt("explore", bootstrap_sha=BOOTSTRAP)
    assert "incumbent is" not in unsaid
    assert "No round has been accepted" not in unsaid


@pytest.mark.parametrize(
    ("budget", "n_max", "attempts", "n0", "words"),
    [
        (6, 2, 12, 5, "gives at most 3 rounds"),
        (20, 4, 12, 5, "give --budget 24 or more"),
        (100, 1, 4, 5, "give --max-attempts 6 or more"),
    ],
)
def test_a_budget_that_never_reaches_an_exploit_round_is_warned_about_in_one_line(
    budget, n_max, attempts, n0, words
):
    warning = never_exploits(ScheduleConfig(n0=n0), budget, n_max, attempts)
    assert warning is not None
    assert words in warning
    assert "never exploits" in warning
    assert "\n" not in warning


@pytest.mark.parametrize(
    ("schedule", "budget", "n_max", "attempts"),
    [
        (ScheduleConfig(), 24, 4, 12),
        (ScheduleConfig(n0=2), 6, 2, 12),
        (ScheduleConfig(kind="explore-only"), 2, 2, 1),
    ],
)
def test_a_budget_with_room_to_exploit_or_a_schedule_without_psi_is_not_warned_about(
    schedule, budget, n_max, attempts
):
    assert never_exploits(schedule, budget, n_max, attempts) is None
