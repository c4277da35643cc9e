"""The offline proposer: its program mutations (pure), and whole rounds against a real run over stdio."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import git
import numpy as np
import pytest
from server_fixtures import ENV_PY, GOOD_REWARD, Run, build_run, round_json, task_md

from arbo_mcp.workspace import RoundState, RunLayout, init_workspace, write_round
from arbo_mcp.workspace.prompts import steering_prompt
from clients.scripted import (
    BROAD,
    NARROW,
    ProgramError,
    code_sha,
    parse_program,
    programs_in_markdown,
    propose,
    round_rng,
    switch_term,
)
from tasks.reacher.env import STATE_FIELDS

ROOT = Path(__file__).resolve().parent.parent
REFERENCE_FILE = ROOT / "tasks" / "reacher" / "reference_reward.py"
REFERENCE = REFERENCE_FILE.read_text()


def load_reward(code: str):
    namespace: dict = {}
    exec(compile(code, "candidate.py", "exec"), namespace)
    return namespace["compute_reward"]


def call_reward(code: str) -> tuple[float, dict[str, float]]:
    """compute_reward on a small fake Reacher state, checked against the reward contract."""
    state = {f.name: np.full(f.shape, 0.1) for f in STATE_FIELDS}
    state["target_pos"] = np.array([0.05, -0.08])
    total, terms = load_reward(code)(state, np.array([0.3, -0.2]))
    assert isinstance(float(total), float)
    assert np.isfinite(total)
    assert all(isinstance(k, str) and k.isidentifier() and np.isfinite(v) for k, v in terms.items())
    return float(total), {k: float(v) for k, v in terms.items()}


def weights(code: str) -> list[float]:
    return sorted(c.value for c in parse_program(code).constants())


# The program's canonical form


def test_the_reference_reward_has_two_terms_each_weighted_by_one_constant():
    program = parse_program(REFERENCE)
    assert [t.name for t in program.terms] == ["distance", "control"]
    assert all(t.enabled for t in program.terms)
    assert weights(REFERENCE) == [1.0, 1.0]
    assert call_reward(program.source()) == call_reward(REFERENCE)


def test_an_inline_term_is_hoisted_and_given_a_weight_without_changing_the_reward():
    program = parse_program(GOOD_REWARD)
    assert [t.name for t in program.terms] == ["distance"]
    assert "distance_term = 1.0 * -distance" in program.source()
    assert call_reward(program.source()) == call_reward(GOOD_REWARD)


def test_switching_a_term_off_zeroes_it_in_the_total_and_keeps_its_name():
    program = parse_program(REFERENCE)
    control = program.terms[1]
    switch_term(control, on=False)
    total, terms = call_reward(program.source())
    assert set(terms) == {"distance", "control"}
    assert terms["control"] == 0.0
    assert total == pytest.approx(terms["distance"])
    switch_term(control, on=True)
    assert call_reward(program.source()) == call_reward(REFERENCE)


def test_a_program_without_compute_reward_is_refused():
    with pytest.raises(ProgramError, match="compute_reward"):
        parse_program("def reward(state, action):\n    return 0.0, {}\n")
    with pytest.raises(ProgramError, match="not valid Python"):
        parse_program("def compute_reward(state, action)\n")


def test_fenced_programs_are_found_in_markdown_but_not_the_contract_signature():
    text = (
        "## Reward contract\n\n    def compute_reward(state, action) -> tuple[float, dict]\n\n"
        f"## Reference reward\n\n```python\n{REFERENCE}```\n"
    )
    assert programs_in_markdown(text) == [REFERENCE]


# The search


def test_broad_candidates_scale_constants_switch_terms_and_keep_the_term_names():
    candidates = propose(REFERENCE, 12, round_rng(0, 1), BROAD)
    assert len(candidates) == 12
    assert len({code_sha(c.code) for c in candidates}) == 12
    assert any(weights(c.code) != [1.0, 1.0] for c in candidates)
    assert any("off" in change for c in candidates for change in c.changes)
    for candidate in candidates:
        _, terms = call_reward(candidate.code)
        assert set(terms) == {"distance", "control"}
        assert any(t.enabled for t in parse_program(candidate.code).terms)
        assert candidate.changes
        assert candidate.hypothesis


def test_narrow_candidates_stay_close_and_never_switch_off_the_only_term():
    candidates = propose(GOOD_REWARD, 20, round_rng(0, 2), NARROW)
    assert candidates
    for candidate in candidates:
        assert parse_program(candidate.code).terms[0].enabled
        assert 0.5 < weights(candidate.code)[0] < 2.0


def test_the_search_is_reproducible_from_seed_and_round():
    first = [c.code for c in propose(REFERENCE, 3, round_rng(4, 7), BROAD)]
    assert first == [c.code for c in propose(REFERENCE, 3, round_rng(4, 7), BROAD)]
    assert first != [c.code for c in propose(REFERENCE, 3, round_rng(4, 8), BROAD)]


def test_candidates_already_tried_are_not_proposed_again():
    tried = frozenset(code_sha(c.code) for c in propose(REFERENCE, 3, round_rng(0, 1), BROAD))
    again = propose(REFERENCE, 3, round_rng(0, 1), BROAD, avoid=tried)
    assert tried.isdisjoint(code_sha(c.code) for c in again)
    assert all(code_sha(c.code) != code_sha(REFERENCE) for c in again)


# Whole rounds over MCP


def proposer(run: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "clients.scripted", "--run", str(run), *extra],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )


def explore_round(layout: RunLayout, bootstrap: str, number: int, samples_used: int = 0) -> None:
    write_round(
        layout,
        RoundState(
            round=number,
            mode="explore",
            steering_prompt=steering_prompt("explore", bootstrap_sha=bootstrap),
            state="proposing",
            candidate_dir=RunLayout.iteration_name(number),
            n_max=3,
            samples_used=samples_used,
            samples_max=20,
            attempts_used=number - 1,
            attempts_max=10,
            bootstrap_sha=bootstrap,
        ),
    )


def round_json_of(layout: RunLayout) -> dict:
    return json.loads(layout.round_json.read_text())


def committed_candidates(commit: git.Commit, folder: str) -> dict[str, str]:
    tree = commit.tree / folder
    return {blob.name: blob.data_stream.read().decode() for blob in tree.blobs}


def check_round(commit: git.Commit, folder: str, expected: int) -> dict[str, str]:
    files = committed_candidates(commit, folder)
    assert sorted(files) == [f"reward{i}.py" for i in range(1, expected + 1)]
    assert set(commit.stats.files) == {f"{folder}/{name}" for name in files} | {"analysis.md"}
    for code in files.values():
        call_reward(code)
    analysis = (commit.tree / "analysis.md").data_stream.read().decode()
    lines = [line for line in analysis.splitlines() if line.startswith("reward")]
    assert [line.split(":")[0] for line in lines] == sorted(files)
    return files


@pytest.fixture
def run(tmp_path: Path) -> Run:
    return build_run(tmp_path / "run")


def test_an_exploit_round_merges_the_winning_probe_commits_once_on_main_and_only_once(run):
    result = proposer(run.root)
    assert result.returncode == 0, result.stderr
    repo = git.Repo(run.layout.workspace)
    head = repo.heads["main"].commit
    assert head.message.startswith("Round 3:")
    merge = head.parents[0]
    assert len(head.parents) == 1
    assert {p.hexsha for p in merge.parents} == {run.bootstrap, run.round1_commit}
    assert repo.active_branch.name == "main"
    check_round(head, "iteration_003", expected=3)
    assert round_json(run)["state"] == "evaluating"
    again = proposer(run.root)
    assert again.returncode == 2
    assert "not proposing" in again.stderr
    assert repo.heads["main"].commit == head


def test_an_explore_round_commits_once_on_a_fresh_branch_from_bootstrap(run):
    explore_round(run.layout, run.bootstrap, 3, samples_used=2)
    main_before = git.Repo(run.layout.workspace).heads["main"].commit.hexsha
    result = proposer(run.root, "--seed-program", str(REFERENCE_FILE))
    assert result.returncode == 0, result.stderr
    repo = git.Repo(run.layout.workspace)
    head = repo.heads["explore/r003-a"].commit
    assert [p.hexsha for p in head.parents] == [run.bootstrap]
    assert repo.heads["main"].commit.hexsha == main_before
    files = check_round(head, "iteration_003", expected=3)
    for code in files.values():
        assert set(call_reward(code)[1]) == {"distance", "control"}
    assert round_json(run)["state"] == "evaluating"


def test_the_seed_program_is_read_from_task_md_when_the_workspace_shows_it(tmp_path):
    layout = RunLayout(tmp_path / "run")
    text = task_md() + f"\n## Reference reward\n\n```python\n{REFERENCE}```\n"
    bootstrap = init_workspace(layout, ENV_PY, text)
    layout.host.mkdir(parents=True, exist_ok=True)
    explore_round(layout, bootstrap, 1)
    result = proposer(layout.root)
    assert result.returncode == 0, result.stderr
    head = git.Repo(layout.workspace).heads["explore/r001-a"].commit
    analysis = (head.tree / "analysis.md").data_stream.read().decode()
    assert "TASK.md" in analysis
    files = check_round(head, "iteration_001", expected=3)
    assert all("control" in call_reward(code)[1] for code in files.values())


def test_with_no_program_to_start_from_the_round_fails_and_asks_for_one(tmp_path):
    layout = RunLayout(tmp_path / "run")
    bootstrap = init_workspace(layout, ENV_PY, task_md())
    layout.host.mkdir(parents=True, exist_ok=True)
    explore_round(layout, bootstrap, 1)
    result = proposer(layout.root)
    assert result.returncode == 2
    assert "--seed-program" in result.stderr
    assert round_json_of(layout)["state"] == "proposing"


def test_two_runs_with_the_same_seed_commit_the_same_files(tmp_path):
    runs = [build_run(tmp_path / name) for name in ("a", "b")]
    started = [
        subprocess.Popen(
            [sys.executable, "-m", "clients.scripted", "--run", str(each.root), "--seed", "5"], cwd=ROOT
        )
        for each in runs
    ]
    assert [process.wait(timeout=60) for process in started] == [0, 0]
    files = []
    for each in runs:
        repo = git.Repo(each.layout.workspace)
        files.append(committed_candidates(repo.heads["main"].commit, "iteration_003"))
    assert files[0] == files[1]


def test_a_folder_that_is_not_a_run_fails_with_a_clear_message(tmp_path):
    result = proposer(tmp_path)
    assert result.returncode != 0
    assert "not a run directory" in result.stderr
    assert "clients.scripted" in result.stderr


def test_candidate_code_is_plain_python_the_ast_reads_back():
    for candidate in propose(REFERENCE, 3, round_rng(1, 1), BROAD):
        assert ast.unparse(ast.parse(candidate.code)) + "\n" == candidate.code
