"""The round texts: every slot filled, the branch protocol of each mode, the three parts joined."""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest

from arbo_mcp.host.schedule import ScheduleConfig
from arbo_mcp.workspace import ReferenceSpread, TaskFacts, TrainingFacts, WorldFact, prompts
from arbo_mcp.workspace.prompts import (
    Incumbent,
    RoundFacts,
    render_instruction,
    render_round_prompt,
    render_task_prompt,
    schedule_plan,
    steering_prompt,
)
from arbo_mcp.workspace.variants import Variant

BOOTSTRAP = "0b5c1e9d7a41f2c3b4a5968778695a4b3c2d1e0f"
INCUMBENT = Incumbent(file="iteration_004/reward3.py", score=0.4125, commit="9f8e7d6c5b4a")

TRAINING = TrainingFacts(
    algorithm="PPO",
    policy="MlpPolicy",
    net_arch="SB3's default",
    n_envs=1,
    gamma=0.9,
    hyperparameters={"n_steps": 512, "gamma": 0.9, "learning_rate": 0.000104019},
    normalize_obs=True,
    normalize_reward=True,
    profile="standard",
    timesteps=300_000,
    episodes=None,
    checkpoints=12,
    eval_episodes=100,
    scored_on="checkpoints",
    seconds=354.0,
    source="rl-baselines3-zoo hyperparams/ppo.yml, Reacher",
)
FACTS = TaskFacts(
    task_id="reacher-test",
    title="Reacher for the prompt tests",
    description="Bring the fingertip of a two-link arm onto a target and hold it there.",
    reward_contract="Define compute_reward(state, action) returning the total and its named terms.",
    acceptance_key="success_rate",
    metric_kind="success_rate",
    metric_range=(0.0, 1.0),
    higher_is_better=True,
    aggregation="share of held-out episodes that end within 5 cm of the target",
    state_fields=("fingertip_pos", "target_pos"),
    episode_steps=50,
    step_seconds=0.02,
    training=TRAINING,
    world=(WorldFact(name="control step", value="0.02 s (50 Hz)"),),
    reference_spread=ReferenceSpread(
        low=0.86, high=0.98, mean=0.91, seeds=(0, 1, 2), profile="standard", measured="2026-12-17"
    ),
    records_trajectories=True,
)
TASK = {"facts": FACTS, "n_max": 7, "max_samples": 61, "max_attempts": 23}

ROUND = {
    "round_number": 12,
    "candidate_dir": "iteration_012",
    "acceptance_key": "success_rate",
    "n_max": 7,
    "samples_used": 38,
    "max_samples": 61,
    "attempts_used": 11,
    "max_attempts": 23,
    "incumbent": INCUMBENT,
}

OBSERVATION_FIELDS = [
    "round",
    "mode",
    "decision",
    "reward",
    "samples_used",
    "attempts_used",
    "raw.candidates[]",
    "file",
    "score",
    "metrics",
    "series",
    "error",
]

READ_TOOLS = [
    "get_round",
    "list_rounds",
    "list_candidates",
    "get_candidate",
    "get_curves",
    "get_traceback",
    "get_trajectories",
    "read_file",
    "search_files",
    "list_files",
    "get_lineage",
    "diff",
]
WRITE_TOOLS = [
    "checkout",
    "merge",
    "write_candidate",
    "write_analysis",
    "commit_round",
    "wait_for_next_round",
]


def round_prompt(mode: str = "exploit", **changes) -> str:
    facts = RoundFacts(**{**ROUND, **changes})
    return render_round_prompt(facts, render_task_prompt(**TASK), mode=mode, bootstrap_sha=BOOTSTRAP)


def has_placeholder(text: str) -> bool:
    return "{" in text or "}" in text or "{{" in text


def test_the_task_prompt_fills_every_task_slot():
    text = render_task_prompt(**TASK)
    for value in ("reacher-test", FACTS.description, FACTS.reward_contract, FACTS.aggregation):
        assert value in text
    assert "`success_rate`" in text
    assert "[0, 1]" in text
    assert "higher is better" in text
    assert "between 1 and 7" in text
    assert "61 samples" in text
    assert "23 attempts" in text
    assert not has_placeholder(text)


def test_the_task_prompt_says_how_a_reward_is_trained_from_the_facts():
    text = render_task_prompt(**TASK)
    training = text[text.index("## How your reward is trained") : text.index("## The world in numbers")]
    for words in (
        "stable-baselines3 PPO",
        "gamma = 0.9",
        "1/(1 - gamma) = 10 steps ahead",
        "300,000 environment steps",
        "standard profile",
        "at most 50 steps of 0.02 s (1 s of simulated time)",
        "divided by a running estimate of the standard deviation",
        "observations are normalised",
        "12 checkpoints, evenly spaced",
        "100 held-out episodes",
        "learning_rate 0.000104019, n_steps 512",
        "rl-baselines3-zoo hyperparams/ppo.yml, Reacher",
    ):
        assert words in training, words
    assert "- control step: 0.02 s (50 Hz)" in text


def test_the_noise_is_the_spread_over_seeds_never_the_references_score():
    text = render_task_prompt(**TASK)
    assert "within a range 0.12 wide (measured 2026-12-17" in text
    assert "seeds 0, 1, 2" in text
    for score in ("0.86", "0.98", "0.91"):
        assert score not in text
    quick = FACTS.model_copy(update={"training": TRAINING.model_copy(update={"profile": "quick"})})
    assert "This run trains on the quick profile" in render_task_prompt(**{**TASK, "facts": quick})
    unmeasured = FACTS.model_copy(update={"reference_spread": None, "world": ()})
    text = render_task_prompt(**{**TASK, "facts": unmeasured})
    assert "Noise:" not in text
    assert "records no measured numbers" in text


def test_a_task_scored_on_its_training_episodes_says_so_and_a_raw_reward_says_its_scale_matters():
    training = TRAINING.model_copy(
        update={
            "algorithm": "DQN",
            "scored_on": "training_episodes",
            "normalize_reward": False,
            "gamma": 0.99,
        }
    )
    text = render_task_prompt(**{**TASK, "facts": FACTS.model_copy(update={"training": training})})
    assert "its best training episode's" in text
    assert "held-out episodes with the deterministic policy" not in text
    assert "exactly as you return it, so its scale matters" in text


def test_a_lower_is_better_metric_says_so():
    facts = FACTS.model_copy(update={"metric_range": (-500.0, 0.0), "higher_is_better": False})
    text = render_task_prompt(**{**TASK, "facts": facts})
    assert "lower is better" in text
    assert "[-500, 0]" in text


def test_the_task_prompt_names_the_metric_summaries_of_the_observation_log():
    text = render_task_prompt(**TASK)
    for name in ("`success_rate_*`", "`gpt_reward_*`", "`rew_<term>_*`"):
        assert name in text


def test_the_instruction_fills_the_round_the_budget_and_the_incumbent():
    text = render_instruction(RoundFacts(**ROUND))
    assert "round: 12" in text
    assert "`iteration_012`" in text
    assert "38 of 61" in text
    assert "11 of 23" in text
    assert "1 to 7" in text
    assert "`iteration_004/reward3.py`, score 0.4125, at commit `9f8e7d6c5b4a`" in text
    assert not has_placeholder(text)


def test_the_instruction_says_when_there_is_no_incumbent_yet():
    text = render_instruction(RoundFacts(**{**ROUND, "incumbent": None}))
    assert "incumbent: none yet" in text
    assert not has_placeholder(text)


def test_the_instruction_shows_a_deadline_only_when_there_is_one():
    assert "deadline" not in render_instruction(RoundFacts(**ROUND))
    text = render_instruction(RoundFacts(**ROUND, deadline="2026-03-01T12:00:00Z"))
    assert "deadline: 2026-03-01T12:00:00Z" in text
    assert not has_placeholder(text)


def test_the_instruction_describes_the_observation_log_with_the_published_field_names():
    text = render_instruction(RoundFacts(**ROUND))
    for field in OBSERVATION_FIELDS:
        assert f"`{field}`" in text, field
    for value in ("accepted", "rejected", "no_commit", "explore", "exploit"):
        assert value in text
    for failure in ("syntax", "contract", "exception", "nan_reward", "timeout", "memory", "duplicate"):
        assert failure in text
    assert ".arbo_history/observations.jsonl" in text


def test_the_instruction_names_every_tool_of_the_server():
    text = render_instruction(RoundFacts(**ROUND))
    for tool in READ_TOOLS + WRITE_TOOLS:
        assert f"`{tool}`" in text, tool


def test_the_instruction_asks_for_exactly_one_commit_and_one_hypothesis_per_candidate():
    text = render_instruction(RoundFacts(**ROUND))
    assert "`commit_round` exactly once" in text
    assert "one hypothesis per" in text


def test_the_explore_prompt_branches_a_new_probe_from_the_bootstrap_commit():
    text = steering_prompt("explore", bootstrap_sha=BOOTSTRAP)
    assert "`explore/<short-name>`" in text
    assert f"bootstrap commit `{BOOTSTRAP}`" in text
    assert "`checkout`" in text
    assert "not from `main` or an earlier probe" in text
    assert text.rstrip().endswith("search_mode: explore")
    assert not has_placeholder(text)


def test_the_exploit_prompt_works_on_main_and_merges_a_winning_probe():
    text = steering_prompt("exploit", bootstrap_sha=BOOTSTRAP)
    assert "`checkout` with `main`" in text
    assert "`merge`" in text
    assert "`explore/*`" in text
    assert text.rstrip().endswith("search_mode: exploit")
    assert not has_placeholder(text)


@pytest.mark.parametrize("mode", ["explore", "exploit"])
def test_both_steering_prompts_demand_exactly_one_commit_per_round(mode):
    text = steering_prompt(mode, bootstrap_sha=BOOTSTRAP)
    assert "exactly one commit" in text
    assert "detached HEAD" in text
    assert "by score alone" in text


def test_the_two_steering_prompts_differ_in_their_mode_guidance():
    explore = steering_prompt("explore", bootstrap_sha=BOOTSTRAP)
    exploit = steering_prompt("exploit", bootstrap_sha=BOOTSTRAP)
    assert explore != exploit
    assert "This round explores." in explore
    assert "This round exploits." in exploit
    assert "This round exploits." not in explore


@pytest.mark.parametrize("mode", ["explore", "exploit"])
def test_the_iid_controls_steering_names_no_incumbent_and_no_earlier_round_even_when_given_one(mode):
    iid = Variant(history="none")
    incumbent = Incumbent(file="iteration_002/reward1.py", score=0.75, commit="c" * 40)
    plan = schedule_plan(ScheduleConfig(), 3, 5, iid)
    text = steering_prompt(mode, bootstrap_sha=BOOTSTRAP, incumbent=incumbent, plan=plan, variant=iid)
    for absent in (
        "incumbent",
        "0.75",
        "iteration_002",
        "c" * 40,
        "accepted yet",
        "earlier probe",
        "winning",
    ):
        assert absent not in text, absent
    assert "exactly one commit" in text
    assert f"holds the bootstrap commit `{BOOTSTRAP}` alone" in text
    assert (
        "This run's schedule steers every round to explore: it would exploit after an accepted round" in plan
    )
    assert text.rstrip().endswith(f"search_mode: {mode}")
    assert not has_placeholder(text)


def test_an_unknown_mode_is_refused():
    with pytest.raises(ValueError, match="explore"):
        steering_prompt("refine", bootstrap_sha=BOOTSTRAP)  # type: ignore[arg-type]


@pytest.mark.parametrize("mode", ["explore", "exploit"])
def test_the_round_prompt_holds_instruction_task_prompt_and_steering_prompt_in_that_order(mode):
    text = round_prompt(mode)
    instruction = render_instruction(RoundFacts(**ROUND)).strip()
    task = render_task_prompt(**TASK).strip()
    steering = steering_prompt(mode, bootstrap_sha=BOOTSTRAP).strip()
    assert text.index(instruction) < text.index(task) < text.index(steering)
    assert not has_placeholder(text)


def test_the_round_prompt_fills_every_slot():
    text = round_prompt("explore")
    expected = [
        "reacher-test",
        FACTS.description,
        FACTS.reward_contract,
        "success_rate",
        "[0, 1]",
        "higher is better",
        "between 1 and 7",
        "38 of 61",
        "11 of 23",
        "round: 12",
        "iteration_004/reward3.py",
        "0.4125",
        "9f8e7d6c5b4a",
        BOOTSTRAP,
        "search_mode: explore",
    ]
    for value in expected:
        assert value in text, value
    assert not has_placeholder(text)


def test_braces_in_the_task_texts_pass_through_unchanged():
    contract = "Return (total, terms) where terms is a dict such as {'distance': -0.1}."
    text = render_task_prompt(**{**TASK, "facts": FACTS.model_copy(update={"reward_contract": contract})})
    assert contract in text


@pytest.mark.parametrize(
    ("field", "value"),
    [("round_number", 0), ("n_max", 0), ("max_samples", 0), ("max_attempts", 0), ("samples_used", -1)],
)
def test_impossible_round_values_are_refused(field, value):
    with pytest.raises(ValueError, match=field):
        RoundFacts(**{**ROUND, field: value})


def imports_of(module) -> set[str]:
    tree = ast.parse(Path(module.__file__).read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module)
    return imported


def test_the_prompts_modules_import_only_the_standard_library_pydantic_and_each_other():
    from arbo_mcp.shared import atomic, vocabulary
    from arbo_mcp.workspace import (
        instruction,
        round_facts,
        session_brief,
        steering,
        task_facts,
        task_prompt,
        variants,
    )

    parts = (instruction, round_facts, session_brief, steering, task_facts, task_prompt, variants)
    allowed = set(sys.stdlib_module_names) | {"__future__", "pydantic"}
    ours = {module.__name__ for module in (prompts, *parts, atomic, vocabulary)}
    for module in (prompts, *parts, atomic, vocabulary):
        imported = imports_of(module)
        assert {m.split(".")[0] for m in imported - ours} <= allowed, (module.__name__, imported - ours)
    assert {m.split(".")[0] for m in imports_of(variants)} <= allowed


def test_the_rendered_texts_carry_no_template_syntax():
    for text in (round_prompt("explore"), round_prompt("exploit", incumbent=None)):
        assert not re.search(r"\{\{|\}\}|\{[a-z_]+\}", text)


def test_a_published_round_renders_the_same_prompt_as_its_values():
    from datetime import UTC, datetime

    from arbo_mcp.workspace.prompts import render_published_round
    from arbo_mcp.workspace.records import Incumbent as RecordIncumbent
    from arbo_mcp.workspace.records import RoundState

    deadline = datetime(2026, 3, 1, 12, 0, 0, 123456, tzinfo=UTC)
    state = RoundState(
        round=12,
        mode="exploit",
        steering_prompt=steering_prompt("exploit", bootstrap_sha=BOOTSTRAP),
        state="proposing",
        candidate_dir="iteration_012",
        n_max=7,
        samples_used=38,
        samples_max=61,
        attempts_used=11,
        attempts_max=23,
        bootstrap_sha=BOOTSTRAP,
        incumbent=RecordIncumbent(file=INCUMBENT.file, score=INCUMBENT.score, commit=BOOTSTRAP),
        deadline=deadline,
    )
    task_prompt = render_task_prompt(**TASK)
    values = {**ROUND, "incumbent": Incumbent(file=INCUMBENT.file, score=INCUMBENT.score, commit=BOOTSTRAP)}
    facts = RoundFacts(**values, deadline="2026-03-01T12:00:00+00:00")
    expected = render_round_prompt(facts, task_prompt, mode="exploit", bootstrap_sha=BOOTSTRAP)
    assert render_published_round(state, task_prompt, "success_rate") == expected
