"""The round texts under the ablation switches: each says only what its variant serves, and keeps the
published field names of the method's prompts."""

from __future__ import annotations

import re

import pytest
from test_prompts import OBSERVATION_FIELDS, ROUND, TASK

from arbo_mcp.workspace.prompts import (
    RoundFacts,
    render_instruction,
    render_session_prompt,
    render_task_prompt,
)
from arbo_mcp.workspace.variants import HISTORIES, Variant

TASK_PROMPT = "# Task: reacher-test\n"
SESSION = {
    "candidate_dir": "iteration_003",
    "acceptance_key": "success_rate",
    "n_max": 7,
    "samples_used": 38,
    "max_samples": 61,
    "attempts_used": 11,
    "max_attempts": 23,
    "round_number": 3,
}


def no_template_syntax(text: str) -> bool:
    return not re.search(r"\{\{|\}\}|\{[a-z_]+\}", text)


@pytest.mark.parametrize("history", [h for h in HISTORIES if h != "none"])
def test_every_history_that_shows_results_keeps_the_published_field_names(history):
    text = render_instruction(RoundFacts(**ROUND), variant=Variant(history=history))
    for field in OBSERVATION_FIELDS:
        assert f"`{field}`" in text, field
    assert no_template_syntax(text)


def test_the_iid_control_says_nothing_of_earlier_rounds_an_incumbent_or_notes():
    text = render_instruction(RoundFacts(**ROUND), variant=Variant(history="none"))
    assert "## No history" in text
    assert "every round's workspace is a fresh copy of the bootstrap commit" in text
    assert "`iteration_012/`: this round's folder, the only one" in text
    for absent in ("incumbent", "earlier rounds found", "Earlier folders are history", "analysis", "`merge`"):
        assert absent not in text, absent
    for field in ("decision", "raw.candidates", "train_log", "series"):
        assert f"`{field}`" not in text, field
    assert no_template_syntax(text)


def test_the_iid_controls_task_prompt_says_no_result_is_shown():
    text = render_task_prompt(**TASK, variant=Variant(history="none"))
    assert "This run shows you no result of any round" in text
    assert "no earlier round's folder is in the workspace" in text
    assert "`success_rate_*`" not in text
    assert "observation log" not in text
    assert "incumbent" not in text
    assert no_template_syntax(text)


def test_without_a_belief_the_instruction_has_no_analysis_and_three_steps():
    text = render_instruction(RoundFacts(**ROUND), variant=Variant(history="no-belief"))
    assert "analysis" not in text
    assert "record your reasoning" not in text
    assert "3. Call `commit_round` exactly once. It records this round's folder in a single commit" in text
    assert "\n4. " not in text


def test_without_observations_the_instruction_points_to_the_last_round_and_no_log():
    text = render_instruction(RoundFacts(**ROUND), variant=Variant(history="no-observations"))
    assert ".arbo_history" not in text
    assert "`last_round`" in text
    assert "Earlier rounds are not shown again." in text
    assert "`list_candidates`" not in text


@pytest.mark.parametrize(
    ("history", "words"), [("retrieval-embed", "TF-IDF"), ("retrieval-ga", "Generative Agents")]
)
def test_the_retrieval_instructions_say_how_observations_are_selected(history, words):
    text = render_instruction(RoundFacts(**ROUND), variant=Variant(history=history))
    assert "`retrieve_history(query, k)`" in text
    assert words in text
    assert ".arbo_history" not in text


def test_the_task_prompt_says_where_the_budget_and_the_metric_summaries_are_shown():
    assert "every line of the observation log says" in render_task_prompt(**TASK)
    bounded = render_task_prompt(**TASK, variant=Variant(history="no-observations"))
    assert "the round (`get_round`) says" in bounded
    assert "In the last round's observation line, `success_rate_*`" in bounded


def test_the_session_prompt_holds_the_task_budget_and_tools_and_nothing_of_the_method():
    text = render_session_prompt(RoundFacts(**SESSION), TASK_PROMPT)
    for value in (
        "61 samples",
        "23",
        "38 samples and 11 rounds",
        "N from 1 to 7",
        "`iteration_003`",
        "# Task: reacher-test",
    ):
        assert value in text, value
    for method in ("search_mode", "explore", "exploit", "analysis.md", "hypothesis", "bootstrap"):
        assert method not in text, method
    assert "wait_for_next_round" in text
    assert no_template_syntax(text)


@pytest.mark.parametrize(
    ("history", "where"),
    [
        ("full", "`get_traceback`"),
        ("no-observations", "`last_round`"),
        ("retrieval-ga", "`retrieve_history`"),
        ("none", "No result comes back"),
    ],
)
def test_the_session_prompt_says_where_results_come_back_in_each_history(history, where):
    assert where in render_session_prompt(
        RoundFacts(**SESSION), TASK_PROMPT, variant=Variant(history=history, schedule="none")
    )


def test_a_schedule_without_steering_has_no_instruction():
    with pytest.raises(ValueError, match="session prompt"):
        render_instruction(RoundFacts(**ROUND), variant=Variant(schedule="none"))
