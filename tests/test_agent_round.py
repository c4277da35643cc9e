"""One whole round as an agent plays it over stdio, on traffic-cologne1 and on Reacher (quick profile): the
training it is told of, a typo caught, the task's own tool set, its uncommitted work in view, and the
round's progress and end (issue 25, "Done when")."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import anyio
import pytest
from mcp import Client, StdioServerParameters

import tasks
from tests.conftest import ROOT
from tests.server_fixtures import error_text, resource_text, structured

CASES = [
    pytest.param(
        "traffic-cologne1", 'state["lane_queu"]', "lane_queue", False, marks=pytest.mark.sumo, id="traffic"
    ),
    pytest.param(
        "reacher", 'state["fingertip_poss"]', "fingertip_pos", True, marks=pytest.mark.mujoco, id="reacher"
    ),
]


def host(runs: Path, task_id: str) -> subprocess.Popen:
    """`arbo run --agent none`: one round of one candidate, whoever is connected proposes."""
    return subprocess.Popen(
        [sys.executable, "-m", "arbo_mcp.cli", "run", "--task", task_id, "--profile", "quick",
         "--budget", "1", "--n-max", "1", "--max-attempts", "1", "--agent", "none", "--round-timeout", "300",
         "--runs-dir", str(runs), "--run-id", "round"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


async def until(condition, seconds: float, step: float = 0.1):
    """The first truthy value of `condition()`, waiting at most `seconds`."""
    with anyio.fail_after(seconds):
        while not (value := await condition()):
            await anyio.sleep(step)
    return value


@pytest.mark.anyio
@pytest.mark.parametrize(("task_id", "typo", "suggested", "trajectories"), CASES)
async def test_an_agent_plays_a_round_over_stdio_with_what_it_needs(
    tmp_path, task_id, typo, suggested, trajectories
):
    task = tasks.make(task_id)
    spec = task.spec
    runner = host(tmp_path, task_id)
    run = tmp_path / "round"
    try:
        await until(lambda: _exists(run / "workspace" / ".arbo" / "round.json"), 120)
        server = StdioServerParameters(
            command=sys.executable, args=["-m", "arbo_mcp.server.cli", "--run", str(run)]
        )
        async with Client(server) as client:
            task_md = resource_text(await client.read_resource("arbo://task"))
            training = task_md[task_md.index("## How your reward is trained") : task_md.index("## The world")]
            assert f"stable-baselines3 {spec.training.algorithm}" in training
            assert f"gamma = {spec.training.hyperparameters.get('gamma', 0.99):g}" in training

            tools = {t.name for t in (await client.list_tools()).tools}
            assert ("get_trajectories" in tools) is trajectories
            prompt = (await client.get_prompt("reward_design")).messages[0].content.text
            assert ("get_trajectories" in prompt) is trajectories

            first = structured(await client.call_tool("get_round", {}))
            assert (first["state"], first["rounds_left"], first["samples_left"]) == ("proposing", 1, 1)
            assert not first["finished"]
            assert "No round has been accepted yet" in first["steering_prompt"]

            structured(await client.call_tool("checkout", {"branch": "explore/reference"}))
            misspelt = f"def compute_reward(state, action):\n    return float({typo}.sum()), {{}}\n"
            refused = error_text(await client.call_tool("write_candidate", {"index": 1, "code": misspelt}))
            assert re.search(
                rf"state has no field '{re.escape(typo[7:-2])}'.*did you mean '{suggested}'", refused
            )

            reference = tasks.reference_reward_file(task).read_text()
            structured(await client.call_tool("write_candidate", {"index": 1, "code": reference}))
            shown = structured(await client.call_tool("diff", {"base": "HEAD"}))
            assert "iteration_001/reward1.py" in shown["files"]
            assert "new file mode" in shown["diff"]
            listed = structured(await client.call_tool("list_files", {"pattern": "iteration_*/*.py"}))
            assert [f["path"] for f in listed["files"]] == ["iteration_001/reward1.py"]
            structured(await client.call_tool("write_analysis", {"text": "reward1: the task's reference.\n"}))
            structured(await client.call_tool("commit_round", {"message": "the reference reward"}))

            async def training_shows() -> dict | None:
                now = structured(await client.call_tool("get_round", {}))
                assert now["state"] == "evaluating", now  # progress must show before the round ends
                return now if now["progress"] and now["progress"][0]["done"] > 0 else None

            evaluating = await until(training_shows, 240, step=0.05)
            (progress,) = evaluating["progress"]
            assert progress["file"] == "iteration_001/reward1.py"
            assert 0 < progress["done"] <= progress["total"] == spec.profile("quick").timesteps

            async def over() -> dict | None:
                now = structured(await client.call_tool("get_round", {}))
                return now if now["finished"] else None

            end = await until(over, 300)
            assert (end["state"], end["rounds_left"], end["samples_left"]) == ("done", 0, 0)
        _, err = runner.communicate(timeout=120)
        assert runner.returncode == 0, err
        assert "never exploits" in err  # one round: the budget's warning
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.wait(timeout=10)


async def _exists(path: Path) -> bool:
    return path.exists()
