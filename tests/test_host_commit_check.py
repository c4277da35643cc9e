"""The host's check of a round's commit, against a real git workspace."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from arbo_mcp.host.commit_check import check_round_commit
from arbo_mcp.workspace import RunLayout, WorkspaceRepo, init_workspace

CODE = "def compute_reward(state, action):\n    return 0.0, {}\n"


@pytest.fixture
def repo(tmp_path: Path):
    layout = RunLayout(tmp_path)
    init_workspace(layout, "# env\n", "# task\n")
    with WorkspaceRepo(layout) as repo:
        yield repo


def write(repo: WorkspaceRepo, path: str, text: str = CODE) -> None:
    target = repo.path / path
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(text)


def check(repo: WorkspaceRepo, base: dict[str, str], folder="iteration_001", mode="explore", n_max=2, left=9):
    return check_round_commit(
        repo, base_heads=base, candidate_dir=folder, mode=mode, n_max=n_max, samples_left=left
    )


def test_no_new_commit_is_no_commit(repo: WorkspaceRepo):
    result = check(repo, repo.branch_heads())
    assert (result.commit, result.files, result.events) == (None, [], [])


def test_one_commit_on_an_explore_branch_gives_its_candidates_in_index_order(repo: WorkspaceRepo):
    base = repo.branch_heads()
    repo.create_explore_branch("probe")
    for name in ("reward2.py", "reward1.py", "notes.txt"):
        write(repo, f"iteration_001/{name}")
    write(repo, "analysis.md", "belief\n")
    sha = repo.commit("Round 1: probe")
    result = check(repo, base)
    assert (result.commit, result.branch, result.parent) == (sha, "explore/probe", base["main"])
    assert result.files == ["iteration_001/reward1.py", "iteration_001/reward2.py"]
    assert result.events == []


def test_files_beyond_n_max_and_beyond_the_samples_left_are_dropped_and_recorded(repo: WorkspaceRepo):
    base = repo.branch_heads()
    for k in (1, 2, 3, 10):
        write(repo, f"iteration_001/reward{k}.py", CODE + f"# {k}\n")
    repo.commit("Round 1")
    result = check(repo, base, n_max=3, left=2)
    assert result.files == ["iteration_001/reward1.py", "iteration_001/reward2.py"]
    assert [(e.kind, e.file) for e in result.events] == [
        ("dropped_beyond_budget", "iteration_001/reward3.py"),
        ("dropped_beyond_n_max", "iteration_001/reward10.py"),
    ]


@pytest.mark.parametrize("outside", ["iteration_002/reward1.py", "env.py", "reward1.py"])
def test_a_commit_touching_anything_but_the_round_folder_and_analysis_is_invalid(repo, outside):
    base = repo.branch_heads()
    write(repo, "iteration_001/reward1.py")
    (repo.path / "env.py").chmod(0o644)
    write(repo, outside, CODE + "# changed\n")
    repo.commit("Round 1")
    result = check(repo, base)
    assert result.commit is None
    assert result.files == []
    assert [e.kind for e in result.events] == ["invalid_commit"]
    assert outside in result.events[0].message


def test_two_commits_are_invalid(repo: WorkspaceRepo):
    base = repo.branch_heads()
    write(repo, "iteration_001/reward1.py")
    repo.commit("Round 1")
    write(repo, "iteration_001/reward2.py")
    repo.commit("Round 1 again")
    result = check(repo, base)
    assert result.commit is None
    assert "exactly one commit" in result.events[0].message


def _probe_then_exploit(repo: WorkspaceRepo) -> tuple[dict[str, str], str]:
    repo.create_explore_branch("probe")
    write(repo, "iteration_001/reward1.py")
    repo.commit("Round 1")
    repo.checkout("main")
    base = repo.branch_heads()
    merge = repo.merge("explore/probe")
    return base, merge


def test_an_exploit_round_may_merge_an_explore_branch_before_its_commit(repo: WorkspaceRepo):
    base, merge = _probe_then_exploit(repo)
    write(repo, "iteration_002/reward1.py", CODE + "# next\n")
    sha = repo.commit("Round 2")
    result = check(repo, base, folder="iteration_002", mode="exploit")
    assert (result.commit, result.branch, result.parent) == (sha, "main", merge)
    assert result.files == ["iteration_002/reward1.py"]


def test_an_explore_round_may_not_merge(repo: WorkspaceRepo):
    base, _ = _probe_then_exploit(repo)
    write(repo, "iteration_002/reward1.py", CODE + "# next\n")
    repo.commit("Round 2")
    result = check(repo, base, folder="iteration_002", mode="explore")
    assert result.commit is None
    assert [e.kind for e in result.events] == ["invalid_commit"]


def test_a_merge_alone_is_not_a_round_commit(repo: WorkspaceRepo):
    base, _ = _probe_then_exploit(repo)
    result = check(repo, base, folder="iteration_002", mode="exploit")
    assert result.commit is None
    assert "is a merge" in result.events[0].message


def test_a_commit_on_a_branch_outside_the_discipline_is_invalid(repo: WorkspaceRepo):
    base = repo.branch_heads()
    subprocess.run(["git", "switch", "--create", "scratch"], cwd=repo.path, check=True, capture_output=True)
    write(repo, "iteration_001/reward1.py")
    repo.commit("Round 1")
    result = check(repo, base)
    assert result.commit is None
    assert "explore/<name>" in result.events[0].message
