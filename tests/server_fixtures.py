"""A real run directory for the server tests: a workspace repo, two observed rounds, round 3 proposing."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import anyio
from mcp_types import CallToolResult

from arbo_mcp.workspace import (
    CandidateError,
    CandidateRecord,
    Incumbent,
    Observation,
    ObservationLog,
    Raw,
    RoundState,
    RunLayout,
    Series,
    TaskFacts,
    TrainingFacts,
    Trajectories,
    WorkspaceRepo,
    init_workspace,
    read_round,
    write_round,
    write_task_facts,
)
from arbo_mcp.workspace.prompts import render_task_prompt, steering_prompt

ENV_PY = '''"""A toy task: reach the target.

State: fingertip_pos (2,), fingertip_vel (2,), target_pos (2,), in metres (and per second).
"""


def success(state):
    return float(abs(state["fingertip_pos"] - state["target_pos"]).sum() < 0.01)
'''

GOOD_REWARD = """import numpy as np


def compute_reward(state, action):
    distance = float(np.linalg.norm(state["fingertip_pos"] - state["target_pos"]))
    return -distance, {"distance": -distance}
"""

CRASHING_REWARD = """def compute_reward(state, action):
    name = "missing"  # computed, so the static check lets it through: it crashes at its first step
    return state[name], {}
"""

CURVE_POINTS = 500


@dataclass(frozen=True)
class Run:
    """The run directory and the facts the tests check against."""

    layout: RunLayout
    bootstrap: str
    round1_commit: str

    @property
    def root(self) -> Path:
        return self.layout.root

    def round(self) -> RoundState:
        return read_round(self.layout)

    def publish_next_round(self) -> RoundState:
        """What the host does after evaluating: publish the next round, proposing."""
        current = self.round()
        number = current.round + 1
        following = current.model_copy(
            update={
                "round": number,
                "state": "proposing",
                "candidate_dir": RunLayout.iteration_name(number),
                "attempts_used": current.attempts_used + 1,
                "progress": [],
            }
        )
        write_round(self.layout, following)
        return following

    def record_no_commit_round(self) -> None:
        """What the host does for a round without a commit: append its line and mirror the log."""
        log = ObservationLog(self.layout.observations)
        last = log.read()[-1]
        log.append(
            Observation(
                round=last.round + 1,
                mode="exploit",
                decision="no_commit",
                reward=None,
                samples_used=last.samples_used,
                attempts_used=last.attempts_used + 1,
            )
        )
        log.mirror_to(self.layout.mirror)


def toy_facts(records_trajectories: bool = True) -> TaskFacts:
    """The toy task's facts, as the host writes them for a real task (`TaskSpec.agent_facts`)."""
    return TaskFacts(
        task_id="toy-reach",
        title="A toy reaching task",
        description="Move the fingertip onto the target.",
        reward_contract="compute_reward(state, action) -> (reward, {term: value})",
        acceptance_key="success_rate",
        metric_kind="success rate",
        metric_range=(0.0, 1.0),
        higher_is_better=True,
        aggregation="the mean success over evaluation episodes",
        state_fields=("fingertip_pos", "fingertip_vel", "target_pos"),
        episode_steps=50,
        step_seconds=0.02,
        training=TrainingFacts(
            algorithm="PPO",
            policy="MlpPolicy",
            net_arch="SB3's default",
            n_envs=1,
            gamma=0.99,
            hyperparameters={},
            normalize_obs=True,
            normalize_reward=True,
            profile="quick",
            timesteps=2048,
            episodes=None,
            checkpoints=2,
            eval_episodes=10,
            scored_on="checkpoints",
            seconds=None,
            source="SB3's defaults",
        ),
        world=(),
        reference_spread=None,
        records_trajectories=records_trajectories,
    )


def task_md() -> str:
    return render_task_prompt(toy_facts(), n_max=3, max_samples=20, max_attempts=10)


def _series(n: int, scale: float) -> Series:
    return Series(timesteps=[i * 100 for i in range(n)], values=[scale * i / n for i in range(n)])


TRAJECTORY_STEPS = 300


def _trajectories() -> Trajectories:
    """Two episodes of TRAJECTORY_STEPS steps: fingertip_pos (2,), target_pos (2,), step (), action (2,)."""
    layout = [
        {"name": "fingertip_pos", "shape": [2]},
        {"name": "target_pos", "shape": [2]},
        {"name": "step", "shape": []},
        {"name": "action", "shape": [2]},
    ]
    episodes = [
        {
            "seed": seed,
            "length": TRAJECTORY_STEPS,
            "stride": 1,
            "steps": list(range(1, TRAJECTORY_STEPS + 1)),
            "rows": [[t / 100, seed, 0.1, 0.2, float(t), 0.5, -0.5] for t in range(1, TRAJECTORY_STEPS + 1)],
        }
        for seed in (0, 1)
    ]
    return Trajectories.model_validate({"layout": layout, "episodes": episodes})


def build_run(root: Path) -> Run:
    """A run after two rounds: round 1 accepted on explore/first (one good, one crashed candidate),
    round 2 without a commit; round 3 (exploit) is proposing with N_max = 3."""
    layout = RunLayout(root)
    bootstrap = init_workspace(layout, ENV_PY, task_md())
    write_task_facts(layout.task_facts, toy_facts())
    with WorkspaceRepo(layout) as repo:
        repo.create_explore_branch("first")
        folder = layout.iteration_dir(1)
        folder.mkdir()
        (folder / "reward1.py").write_text(GOOD_REWARD)
        (folder / "reward2.py").write_text(CRASHING_REWARD)
        layout.analysis_md.write_text("# Round 1\n\nreward1: distance only. reward2: a probe.\n")
        commit = repo.commit("Round 1: distance shaping", ["iteration_001", "analysis.md"])
    good = CandidateRecord(
        file="iteration_001/reward1.py",
        score=0.5,
        metrics={"success_rate_mean": 0.3, "gpt_reward_mean": -0.2},
        series={
            "gpt_reward": _series(CURVE_POINTS, -1.0),
            "rew_distance": _series(CURVE_POINTS, -1.0),
            "success_rate": _series(10, 0.5),
        },
        code_sha="a" * 64,
        seconds=12.5,
        timesteps=5000,
        trajectories=_trajectories(),
    )
    crashed = CandidateRecord(
        file="iteration_001/reward2.py",
        score=None,
        error=CandidateError(
            kind="exception",
            message="KeyError: 'missing'",
            traceback="Traceback (most recent call last):\n  File \"reward2.py\", line 3\nKeyError: 'missing'\n",
        ),
        train_log="reward worker raised KeyError",
        code_sha="b" * 64,
        seconds=0.4,
    )
    layout.host.mkdir(parents=True, exist_ok=True)
    log = ObservationLog(layout.observations)
    log.append(
        Observation(
            round=1,
            mode="explore",
            decision="accepted",
            reward=0.5,
            commit=commit,
            branch="explore/first",
            parent=bootstrap,
            samples_used=2,
            attempts_used=1,
            raw=Raw(candidates=[good, crashed]),
        )
    )
    log.append(
        Observation(
            round=2, mode="explore", decision="no_commit", reward=None, samples_used=2, attempts_used=2
        )
    )
    log.mirror_to(layout.mirror)
    write_round(
        layout,
        RoundState(
            round=3,
            mode="exploit",
            steering_prompt=steering_prompt("exploit", bootstrap_sha=bootstrap),
            state="proposing",
            candidate_dir="iteration_003",
            n_max=3,
            samples_used=2,
            samples_max=20,
            attempts_used=2,
            attempts_max=10,
            bootstrap_sha=bootstrap,
            incumbent=Incumbent(file="iteration_001/reward1.py", score=0.5, commit=commit),
        ),
    )
    return Run(layout, bootstrap, commit)


def structured(result: CallToolResult) -> dict:
    """The structured result of a successful call (fails with the tool's error text otherwise)."""
    assert not result.is_error, result.content[0].text if result.content else result
    assert result.structured_content is not None
    return result.structured_content


def error_text(result: CallToolResult) -> str:
    """The text of a refused call."""
    assert result.is_error, f"expected a refusal, got {result.structured_content}"
    return " ".join(block.text for block in result.content if block.type == "text")


def resource_text(result) -> str:
    return result.contents[0].text


def round_json(run: Run) -> dict:
    return json.loads(run.layout.round_json.read_text())


async def wait_for_port(host: str, port: int, seconds: float = 20.0) -> None:
    """Until something accepts TCP connections on host:port, bounded."""
    with anyio.fail_after(seconds):
        while True:
            try:
                stream = await anyio.connect_tcp(host, port)
            except OSError:
                await anyio.sleep(0.05)
                continue
            await stream.aclose()
            return
