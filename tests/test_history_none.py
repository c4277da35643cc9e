"""`--history none`, the IID control: an agent cannot read anything of an earlier round (its results,
its code, its notes, its commits and branches) by any tool, resource or prompt of the server, nor by
any file or git object of the workspace, because the host gives every round a fresh copy of the
bootstrap commit and keeps the rounds in `host/rounds.git`.

The run is test_no_observations.py's: three recorded rounds whose results, code, notes and commit
messages carry marker strings, round 4 proposing. Under `full` the same reads find every marker.
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
from pathlib import Path

import pytest
from ablation_fixtures import variant_run
from mcp import Client
from server_fixtures import GOOD_REWARD, Run, structured, toy_facts
from test_no_observations import PAST, SECOND_REWARD, THIRD_REWARD, build_marked_run, read_everything

from arbo_mcp.host.errors import HostError
from arbo_mcp.host.fresh_workspace import FreshWorkspace
from arbo_mcp.host.round_progress import RoundProgress
from arbo_mcp.server import build_server
from arbo_mcp.workspace import ObservationLog, WorkspaceRepo, read_round
from arbo_mcp.workspace.round_archive import RoundArchive, scored_commits
from arbo_mcp.workspace.untrusted import MAX_DEPTH, empty_folder

pytestmark = pytest.mark.anyio

CODE = ("-2.0 * distance", "-3.0 * distance", "np.linalg.norm")
"""The earlier rounds' candidates (GOOD_REWARD's norm is in rounds 1 and 3 alike)."""
NOTES = ("reward1: the distance", "thrice the distance", "a probe", "a second file", "explore/one")
"""Their analysis.md, commit messages and branch."""
LAST = ("LAST-ROUND-LOG", "0.7654321")
"""Round 3's results, which no-observations shows and this history does not."""


def earlier_commits(run: Run) -> set[str]:
    lines = ObservationLog(run.layout.observations).read()
    return {sha for o in lines for sha in (o.commit, o.parent) if sha and sha != run.bootstrap}


def markers(run: Run) -> tuple[str, ...]:
    return (*PAST, *LAST, *CODE, *NOTES, *earlier_commits(run))


def found(run: Run, text: str) -> list[str]:
    return [marker for marker in markers(run) if marker in text]


@pytest.fixture
def iid_run(tmp_path) -> Run:
    return build_marked_run(tmp_path / "run", "none")


async def test_the_same_reads_under_the_full_history_find_every_earlier_round(tmp_path):
    run = build_marked_run(tmp_path / "run", "full")
    reader, _ = await read_everything(run)
    assert set(found(run, "\n".join(reader.seen))) == set(markers(run))


async def test_no_tool_resource_or_prompt_shows_anything_of_an_earlier_round(iid_run):
    reader, current = await read_everything(iid_run)
    assert found(iid_run, "\n".join(reader.seen)) == []
    # The round as the agent reads it: the budget and its number, no incumbent, progress or last round.
    assert (current["round"], current["samples_used"], current["attempts_used"]) == (4, 3, 3)
    assert not {"incumbent", "progress", "last_round"} & set(current)
    assert "incumbent" not in current["steering_prompt"]


async def test_the_workspace_is_the_bootstrap_commit_alone(iid_run):
    async with Client(build_server(iid_run.root)) as client:
        lineage = structured(await client.call_tool("get_lineage", {}))
        files = structured(await client.call_tool("list_files", {}))
    assert lineage["branches"] == {"main": iid_run.bootstrap}
    assert [c["commit"] for c in lineage["commits"]] == [iid_run.bootstrap]
    assert {f["path"] for f in files["files"]} == {
        ".gitignore", "TASK.md", "env.py", ".arbo/round.json", ".arbo/task.json"
    }  # fmt: skip
    assert stat.S_IMODE(os.stat(iid_run.layout.env_py).st_mode) == 0o444


def test_no_file_or_git_object_of_the_workspace_holds_anything_of_an_earlier_round(iid_run):
    workspace = iid_run.layout.workspace
    texts = [path.read_bytes().decode(errors="replace") for path in workspace.rglob("*") if path.is_file()]
    objects = git(workspace, "cat-file", "--batch-all-objects", "--batch")
    refs = git(workspace, "for-each-ref") + git(workspace, "reflog", "--all")
    assert found(iid_run, "\n".join(texts) + objects + refs) == []
    # The bootstrap commit, its tree and its three files: no other object.
    assert git(workspace, "cat-file", "--batch-all-objects", "--batch-check").count("\n") == 5
    assert not iid_run.layout.mirror.exists()
    assert not iid_run.layout.analysis_md.exists()


def test_the_host_keeps_every_round_and_reads_the_scored_code_from_its_archive(iid_run):
    lines = ObservationLog(iid_run.layout.observations).read()
    with scored_commits(iid_run.layout) as repo:
        assert repo.read_file_at(lines[0].commit, "iteration_001/reward2.py") == SECOND_REWARD
        assert repo.read_file_at(lines[2].commit, "iteration_003/reward1.py") == THIRD_REWARD
    refs = git(iid_run.layout.round_archive, "for-each-ref", "--format=%(refname)")
    assert "refs/rounds/001/commit" in refs
    assert "refs/rounds/003/heads/explore/one" in refs
    assert "refs/rounds/002/commit" not in refs  # round 2 had no commit


async def test_a_round_committed_in_the_fresh_workspace_is_archived_and_absent_from_the_next(iid_run):
    fresh = FreshWorkspace(iid_run.layout, iid_run.bootstrap, toy_facts())
    async with Client(build_server(iid_run.root)) as client:
        structured(await client.call_tool("checkout", {"branch": "explore/fourth"}))
        marked = GOOD_REWARD.replace("-distance, {", "-4.0 * distance, {")
        structured(await client.call_tool("write_candidate", {"index": 1, "code": marked}))
        done = structured(await client.call_tool("commit_round", {}))
    assert done["files"] == ["iteration_004/reward1.py"]
    fresh.keep(4, done["commit"])
    fresh.keep(4, done["commit"])  # a resumed host keeps it again: nothing changes
    iid_run.publish_next_round()
    fresh.reset()
    workspace = iid_run.layout.workspace
    assert "-4.0 * distance" not in git(workspace, "cat-file", "--batch-all-objects", "--batch")
    assert not (workspace / "iteration_004").exists()
    assert read_round(iid_run.layout).round == 5  # the published round survives the reset
    with scored_commits(iid_run.layout) as repo:
        assert repo.read_file_at(done["commit"], "iteration_004/reward1.py") == marked
    fresh.reset()  # a resumed host resets a fresh workspace again: the same bootstrap
    with WorkspaceRepo(iid_run.layout) as repo:
        assert repo.branch_heads() == {"main": iid_run.bootstrap}


def test_the_reset_removes_whatever_a_shell_agent_left_and_follows_no_link(iid_run, tmp_path):
    workspace = iid_run.layout.workspace
    outside = tmp_path / "outside"
    (outside / "kept").mkdir(parents=True)
    (outside / "kept" / "file").write_text("the host's\n")
    (workspace / "to-outside").symlink_to(outside)
    (workspace / ".git" / "to-outside").symlink_to(outside / "kept")
    (workspace / "notes").mkdir()
    (workspace / "notes" / "round3.md").write_text("MARKER-R1-LOG copied by hand\n")
    (workspace / "notes").chmod(0o500)
    deep = workspace.joinpath(*["d"] * (MAX_DEPTH + 5))
    deep.mkdir(parents=True)
    (deep / "stash.py").write_text(THIRD_REWARD)
    os.mkfifo(workspace / "pipe")
    commit = git(workspace, "commit-tree", "-m", "hidden", f"{iid_run.bootstrap}^{{tree}}").strip()
    git(workspace, "update-ref", "refs/hidden/keep", commit)
    git(workspace, "tag", "round3", commit)
    (workspace / ".git" / "objects" / "pack" / "junk.pack").write_bytes(b"MARKER-R1-LOG")
    FreshWorkspace(iid_run.layout, iid_run.bootstrap, toy_facts()).reset()
    assert sorted(p.name for p in workspace.iterdir()) == [".arbo", ".git", ".gitignore", "TASK.md", "env.py"]
    assert git(workspace, "for-each-ref", "--format=%(refname)").split() == ["refs/heads/main"]
    assert found(iid_run, git(workspace, "cat-file", "--batch-all-objects", "--batch")) == []
    assert (outside / "kept" / "file").read_text() == "the host's\n"
    assert sorted(p.name for p in iid_run.layout.host.iterdir() if p.name.startswith("fresh-")) == []
    assert json.loads(iid_run.layout.task_facts.read_text())["task_id"] == "toy-reach"


def test_a_reset_the_host_died_in_is_done_again_on_resume(iid_run):
    layout = iid_run.layout
    empty_folder(layout.workspace)  # the host was killed after emptying the workspace, before the copy
    with scored_commits(layout) as repo:  # what a resumed host reads its bootstrap from
        assert repo.bootstrap_sha == iid_run.bootstrap
    FreshWorkspace(layout, iid_run.bootstrap, toy_facts()).reset()
    with WorkspaceRepo(layout) as repo:
        assert repo.branch_heads() == {"main": iid_run.bootstrap}


def test_an_archive_left_unfinished_by_a_crash_is_made_again_whole(tmp_path):
    run = build_marked_run(tmp_path / "run", "full")
    unfinished = run.layout.host / ".rounds.git.unfinished"
    unfinished.mkdir()
    (unfinished / "HEAD").write_text("ref: refs/heads/main\n")  # made, and the push never came
    FreshWorkspace(run.layout, run.bootstrap, toy_facts()).reset()
    assert not unfinished.exists()
    assert git(run.layout.round_archive, "rev-parse", "refs/heads/main").strip() == run.bootstrap


def test_an_archive_whose_main_was_changed_stops_the_reset_with_a_sentence(iid_run):
    archive = iid_run.layout.round_archive
    other = git(archive, "for-each-ref", "--format=%(objectname)", "refs/rounds/003/commit").strip()
    git(archive, "update-ref", "refs/heads/main", other)
    with pytest.raises(HostError, match="not the run's bootstrap commit"):
        FreshWorkspace(iid_run.layout, iid_run.bootstrap, toy_facts()).reset()


def test_an_evaluating_round_publishes_no_progress_when_results_are_hidden(tmp_path):
    run = variant_run(tmp_path / "run", "none")
    evaluating = read_round(run.layout).model_copy(update={"state": "evaluating"})
    heard = []
    files = ["iteration_003/reward1.py"]
    with RoundProgress(
        run.layout, evaluating, files, 2048, also=lambda *a: heard.append(a), publish=False
    ) as p:
        p(files[0], 512, 2048)
        p(files[0], 2048, 2048)
    assert read_round(run.layout).progress == []
    assert heard == [(files[0], 512, 2048), (files[0], 2048, 2048)]  # the CLI's bars still hear it


def test_an_archive_is_made_once_from_the_bootstrap(tmp_path):
    run = variant_run(tmp_path / "run", "none")
    archive = RoundArchive(run.layout.round_archive)
    assert archive.exists()
    assert git(archive.path, "rev-parse", "refs/heads/main").strip() == run.bootstrap
    assert git(archive.path, "config", "receive.fsckObjects").strip() == "true"


def git(where: Path, *args: str) -> str:
    done = subprocess.run(["git", *args], cwd=where, capture_output=True, check=True)
    return done.stdout.decode(errors="replace")
