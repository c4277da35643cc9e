"""Git operations on a real workspace repository: bootstrap, branch discipline, merge, lineage."""

from __future__ import annotations

import stat
import subprocess

import pytest

from arbo_mcp.workspace import (
    BranchError,
    GitOpError,
    MergeConflictError,
    NothingToCommitError,
    NotInCommitError,
    RunLayout,
    WorkspaceExistsError,
    WorkspaceRepo,
    explore_branch,
    init_workspace,
)

ENV_PY = "STATE = ['fingertip', 'target']\n"
TASK_MD = "# Reacher\nReach the target.\n"


@pytest.fixture
def layout(tmp_path) -> RunLayout:
    return RunLayout(tmp_path / "run")


@pytest.fixture
def bootstrap(layout) -> str:
    return init_workspace(layout, ENV_PY, TASK_MD)


@pytest.fixture
def repo(layout, bootstrap):
    with WorkspaceRepo(layout) as opened:
        yield opened


def write(layout: RunLayout, path: str, text: str) -> None:
    target = layout.workspace / path
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(text)


def round_commit(repo: WorkspaceRepo, layout: RunLayout, round: int, belief: str, reward: str = "r") -> str:
    folder = RunLayout.iteration_name(round)
    write(
        layout, f"{folder}/reward1.py", f"def compute_reward(state, action):\n    return {reward!r}, {{}}\n"
    )
    write(layout, "analysis.md", belief)
    return repo.commit(f"Round {round}", [folder, "analysis.md"])


def git(layout: RunLayout, *args: str) -> str:
    return subprocess.run(
        ["git", *args], cwd=layout.workspace, check=True, capture_output=True, text=True
    ).stdout.strip()


def test_the_bootstrap_commit_on_main_holds_the_task_and_env_py_is_read_only(layout, bootstrap, repo):
    assert repo.current_branch() == "main"
    assert repo.head_sha() == bootstrap == repo.bootstrap_sha
    assert repo.files_changed(bootstrap) == [".gitignore", "TASK.md", "env.py"]
    assert repo.read_file_at(bootstrap, "env.py") == ENV_PY
    assert repo.read_file_at(bootstrap, "TASK.md") == TASK_MD
    assert stat.S_IMODE(layout.env_py.stat().st_mode) == 0o444
    assert git(layout, "config", "--local", "user.name") == "arbo"


def test_the_host_folders_are_ignored_by_git(layout, repo):
    write(layout, ".arbo/round.json", "{}")
    write(layout, ".arbo_history/observations.jsonl", "")
    with pytest.raises(NothingToCommitError, match="nothing to commit"):
        repo.commit("host files")


def test_a_workspace_is_initialised_only_once(layout, bootstrap):
    with pytest.raises(WorkspaceExistsError, match="already holds files"):
        init_workspace(layout, ENV_PY, TASK_MD)


def test_opening_a_folder_that_is_no_repository_says_so(tmp_path):
    with pytest.raises(GitOpError, match="not a workspace git repository"):
        WorkspaceRepo(tmp_path)


def test_an_explore_branch_starts_at_the_bootstrap_commit_even_after_main_moved(layout, bootstrap, repo):
    round_commit(repo, layout, 1, "main's belief")
    assert repo.create_explore_branch("wide-reach") == "explore/wide-reach"
    assert repo.current_branch() == "explore/wide-reach"
    assert repo.head_sha() == bootstrap
    assert not (layout.workspace / "iteration_001").exists()
    first = round_commit(repo, layout, 2, "probe belief")
    assert repo.commits_since(bootstrap, heads=["explore/wide-reach"])[0].sha == first


@pytest.mark.parametrize("name", ["a", "probe-1", "x_y", "explore/ok", "a" * 40])
def test_allowed_explore_names_become_explore_branches(name):
    assert explore_branch(name) == "explore/" + name.removeprefix("explore/")


@pytest.mark.parametrize(
    "name", ["", "Wide", "-x", "_x", "a" * 41, "a/b", "../x", "x y", "explore/", "x.lock", "é", "x\n"]
)
def test_explore_names_outside_the_allowed_set_are_refused(repo, name):
    with pytest.raises(BranchError, match="1 to 40 characters"):
        repo.create_explore_branch(name)
    assert repo.current_branch() == "main"


def test_an_existing_explore_branch_is_not_created_again(repo):
    repo.create_explore_branch("probe")
    repo.checkout("main")
    with pytest.raises(BranchError, match="already exists"):
        repo.create_explore_branch("probe")


@pytest.mark.parametrize(
    ("branch", "words"), [("explore/nope", "there is no branch"), ("feature", "main or explore")]
)
def test_checking_out_a_branch_that_is_not_allowed_or_absent_is_refused(repo, branch, words):
    with pytest.raises(BranchError, match=words):
        repo.checkout(branch)


def test_a_commit_records_only_the_paths_given(layout, repo):
    write(layout, "stray.txt", "not part of the round")
    sha = round_commit(repo, layout, 1, "belief")
    assert repo.files_changed(sha) == ["analysis.md", "iteration_001/reward1.py"]
    assert git(layout, "status", "--porcelain") == "?? stray.txt"
    with pytest.raises(NothingToCommitError):
        repo.commit("again", ["analysis.md"])


def test_a_file_is_read_as_committed_not_as_in_the_working_tree(layout, repo):
    sha = round_commit(repo, layout, 1, "committed belief")
    write(layout, "analysis.md", "edited afterwards")
    assert repo.read_file_at(sha, "analysis.md") == "committed belief"
    with pytest.raises(NotInCommitError, match="is not in commit"):
        repo.read_file_at(sha, "iteration_001/reward9.py")
    with pytest.raises(NotInCommitError, match="is a folder"):
        repo.read_file_at(sha, "iteration_001")
    with pytest.raises(NotInCommitError, match="no commit"):
        repo.read_file_at("f" * 40, "analysis.md")


def test_merging_a_probe_folds_it_into_main_with_a_merge_commit(layout, repo):
    main_round = round_commit(repo, layout, 1, "main belief")
    repo.create_explore_branch("probe")
    probe_round = round_commit(repo, layout, 2, "probe belief")
    repo.checkout("main")
    merged = repo.merge("explore/probe")
    assert repo.current_branch() == "main"
    info = repo.commits_since(main_round, heads=["refs/heads/main"])
    assert [c.sha for c in info] == [probe_round, merged]
    assert info[-1].parents == [main_round, probe_round]
    assert repo.files_changed(merged) == ["analysis.md", "iteration_002/reward1.py"]
    assert (layout.workspace / "iteration_001").is_dir()
    assert (layout.workspace / "iteration_002").is_dir()


def test_a_merge_that_conflicts_only_in_the_belief_takes_the_probes(layout, repo):
    round_commit(repo, layout, 1, "main belief\n")
    repo.create_explore_branch("probe")
    round_commit(repo, layout, 2, "probe belief\n")
    repo.checkout("main")
    merged = repo.merge("explore/probe")
    assert repo.read_file_at(merged, "analysis.md") == "probe belief\n"
    assert git(layout, "status", "--porcelain") == ""


def test_a_merge_that_conflicts_elsewhere_is_aborted_and_leaves_main_as_it_was(layout, repo):
    head = round_commit(repo, layout, 1, "belief", reward="main")
    repo.create_explore_branch("probe")
    round_commit(repo, layout, 1, "belief", reward="probe")
    repo.checkout("main")
    with pytest.raises(MergeConflictError, match=r"iteration_001/reward1\.py") as caught:
        repo.merge("explore/probe")
    assert caught.value.paths == ["iteration_001/reward1.py"]
    assert repo.head_sha() == head
    assert git(layout, "status", "--porcelain") == ""
    # (--git-dir may answer relative to the workspace: resolve it there, not in the test's cwd.)
    assert not (layout.workspace / git(layout, "rev-parse", "--git-dir") / "MERGE_HEAD").exists()


def test_a_merge_runs_only_from_main_and_only_once(layout, repo):
    repo.create_explore_branch("probe")
    round_commit(repo, layout, 1, "probe belief")
    with pytest.raises(BranchError, match="check out main"):
        repo.merge("explore/probe")
    repo.checkout("main")
    with pytest.raises(BranchError, match="into itself"):
        repo.merge("main")
    repo.merge("explore/probe")
    with pytest.raises(NothingToCommitError, match="already part of main"):
        repo.merge("explore/probe")


def test_commits_since_the_rounds_branch_heads_are_exactly_the_rounds_new_commits(layout, bootstrap, repo):
    repo.create_explore_branch("probe")
    probe = round_commit(repo, layout, 1, "probe")
    repo.checkout("main")
    opened = repo.branch_heads()
    merged = repo.merge("explore/probe")
    this_round = round_commit(repo, layout, 2, "exploit")
    assert [c.sha for c in repo.commits_since(opened.values())] == [merged, this_round]
    assert [c.subject for c in repo.commits_since(opened.values())] == [
        "Merge explore/probe into main",
        "Round 2",
    ]
    assert [c.sha for c in repo.commits_since(bootstrap)][:1] == [probe]
    with pytest.raises(NotInCommitError, match="unknown commit"):
        repo.commits_since("e" * 40)


def test_a_commit_made_on_another_branch_than_head_still_counts_as_new(layout, repo):
    opened = repo.branch_heads()
    repo.create_explore_branch("probe")
    probe = round_commit(repo, layout, 1, "probe")
    repo.checkout("main")
    assert [c.sha for c in repo.commits_since(opened.values())] == [probe]


def test_the_lineage_lists_branches_commits_and_parents(layout, bootstrap, repo):
    first = round_commit(repo, layout, 1, "main")
    repo.create_explore_branch("probe")
    probe = round_commit(repo, layout, 2, "probe")
    lineage = repo.lineage()
    assert lineage.bootstrap_sha == bootstrap
    assert lineage.current_branch == "explore/probe"
    assert {(b.name, b.head) for b in lineage.branches} == {("main", first), ("explore/probe", probe)}
    by_sha = {c.sha: c for c in lineage.commits}
    assert lineage.commits[0].sha == bootstrap
    assert by_sha[bootstrap].parents == []
    assert by_sha[first].parents == [bootstrap]
    assert by_sha[probe].parents == [bootstrap]
    assert by_sha[probe].files == ["analysis.md", "iteration_002/reward1.py"]


def test_a_detached_head_made_by_hand_is_reported_not_used(layout, bootstrap, repo):
    git(layout, "checkout", "--quiet", "--detach", bootstrap)
    with pytest.raises(BranchError, match="detached"):
        repo.current_branch()
    with pytest.raises(BranchError, match="detached"):
        repo.commit("on nothing")
    assert repo.lineage().current_branch is None
    repo.checkout("main")
    assert repo.current_branch() == "main"


def test_workspace_hooks_and_the_users_global_config_play_no_part(layout, repo, tmp_path, monkeypatch):
    marker = tmp_path / "hook-ran"
    hook = layout.workspace / ".git" / "hooks" / "pre-commit"
    hook.write_text(f"#!/bin/sh\ntouch {marker}\n")
    hook.chmod(0o755)
    home = tmp_path / "home"
    home.mkdir()
    (home / ".gitconfig").write_text("[commit]\n\tgpgsign = true\n[user]\n\tname = Someone Else\n")
    monkeypatch.setenv("HOME", str(home))
    sha = round_commit(repo, layout, 1, "belief")
    assert not marker.exists()
    assert git(layout, "log", "-1", "--format=%an <%ae> / %cn", sha) == "arbo <arbo@localhost> / arbo"
