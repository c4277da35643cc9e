"""The MCP server through a real in-process client session: every tool, resource and the prompt."""

from __future__ import annotations

import json
import os
import subprocess

import pytest
from server_fixtures import (
    CRASHING_REWARD,
    CURVE_POINTS,
    GOOD_REWARD,
    error_text,
    resource_text,
    round_json,
    structured,
)

from arbo_mcp.server.app import TOOLS
from arbo_mcp.workspace import WorkspaceRepo, write_round

pytestmark = pytest.mark.anyio


async def test_the_server_offers_exactly_the_contracted_tools(client):
    tools = (await client.list_tools()).tools
    assert (
        {tool.name for tool in tools}
        == TOOLS
        == {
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
            "checkout",
            "merge",
            "write_candidate",
            "write_analysis",
            "commit_round",
            "wait_for_next_round",
        }
    )


async def test_read_tools_are_read_only_and_every_tool_declares_an_output_schema(client):
    writers = {"checkout", "merge", "write_candidate", "write_analysis", "commit_round"}
    for tool in (await client.list_tools()).tools:
        assert tool.output_schema is not None, tool.name
        assert tool.description, tool.name
        assert tool.annotations.read_only_hint is (tool.name not in writers), tool.name


async def test_get_round_returns_the_published_round(client, run):
    result = structured(await client.call_tool("get_round", {}))
    assert result["round"] == 3
    assert result["mode"] == "exploit"
    assert result["state"] == "proposing"
    assert result["incumbent"]["commit"] == run.round1_commit
    assert "search_mode: exploit" in result["steering_prompt"]


async def test_list_rounds_summarises_every_round_and_pages_with_a_cursor(client):
    first = structured(await client.call_tool("list_rounds", {"limit": 1}))
    assert [r["round"] for r in first["rounds"]] == [1]
    assert first["truncated"] is True
    assert first["rounds"][0]["best_file"] == "iteration_001/reward1.py"
    assert first["rounds"][0]["failed"] == 1
    assert first["rounds"][0]["best_score"] == 0.5
    second = structured(await client.call_tool("list_rounds", {"limit": 1, "cursor": first["next_cursor"]}))
    assert [r["decision"] for r in second["rounds"]] == ["no_commit"]
    assert second["truncated"] is False
    assert second["next_cursor"] is None


async def test_list_candidates_filters_by_failure_and_score_and_returns_only_the_chosen_fields(client):
    failed = structured(
        await client.call_tool("list_candidates", {"failure": "exception", "fields": ["file"]})
    )
    assert failed["candidates"] == [{"file": "iteration_001/reward2.py"}]
    scored = structured(await client.call_tool("list_candidates", {"min_score": 0.4}))
    assert [c["file"] for c in scored["candidates"]] == ["iteration_001/reward1.py"]
    assert set(scored["candidates"][0]) == {"round", "file", "score", "failure", "stopped_at"}
    by_round = structured(
        await client.call_tool("list_candidates", {"round": 1, "sort": "round", "limit": 1})
    )
    assert by_round["total"] == 2
    assert by_round["truncated"] is True
    assert structured(await client.call_tool("list_candidates", {"round": 2}))["candidates"] == []


async def test_list_candidates_puts_unscored_candidates_last_when_sorting_by_score(client):
    rows = structured(await client.call_tool("list_candidates", {"fields": ["score"], "descending": False}))
    assert [c["score"] for c in rows["candidates"]] == [0.5, None]


async def test_get_candidate_returns_the_committed_code_and_the_record(client):
    detail = structured(await client.call_tool("get_candidate", {"file": "iteration_001/reward1.py"}))
    assert detail["code"] == GOOD_REWARD
    assert detail["score"] == 0.5
    assert detail["curves"] == {"gpt_reward": CURVE_POINTS, "rew_distance": CURVE_POINTS, "success_rate": 10}
    unknown = await client.call_tool("get_candidate", {"file": "iteration_009/reward1.py"})
    assert "list_candidates" in error_text(unknown)


async def test_get_curves_downsamples_to_max_points_keeping_both_ends(client):
    curves = structured(
        await client.call_tool(
            "get_curves", {"file": "iteration_001/reward1.py", "names": ["gpt_reward"], "max_points": 7}
        )
    )
    series = curves["curves"]["gpt_reward"]
    assert len(series["values"]) == 7
    assert series["timesteps"][0] == 0
    assert series["timesteps"][-1] == (CURVE_POINTS - 1) * 100
    assert curves["downsampled"] is True
    assert set(curves["available"]) == {"gpt_reward", "rew_distance", "success_rate"}
    missing = await client.call_tool(
        "get_curves", {"file": "iteration_001/reward1.py", "names": ["rew_nope"]}
    )
    assert "rew_distance" in error_text(missing)


async def test_get_traceback_shows_why_a_candidate_failed(client):
    view = structured(await client.call_tool("get_traceback", {"file": "iteration_001/reward2.py"}))
    assert view["failed"] is True
    assert view["failure"] == "exception"
    assert "KeyError" in view["traceback"]
    assert (
        structured(await client.call_tool("get_traceback", {"file": "iteration_001/reward1.py"}))["failed"]
        is False
    )


async def test_read_file_reads_a_line_range_of_any_workspace_file(client):
    whole = structured(await client.call_tool("read_file", {"path": "env.py"}))
    assert whole["text"].startswith('"""A toy task')
    part = structured(await client.call_tool("read_file", {"path": "env.py", "start_line": 2, "end_line": 3}))
    assert part["start_line"] == 2
    assert part["end_line"] == 3
    assert part["text"] == "".join(whole["text"].splitlines(keepends=True)[1:3])
    mirror = structured(await client.call_tool("read_file", {"path": ".arbo_history/observations.jsonl"}))
    assert mirror["total_lines"] == 2


async def test_search_files_finds_lines_by_regex_and_skips_git(client):
    found = structured(await client.call_tool("search_files", {"pattern": r"def compute_reward"}))
    assert {(m["path"], m["line"]) for m in found["matches"]} == {
        ("iteration_001/reward1.py", 4),
        ("iteration_001/reward2.py", 1),
    }
    assert not any(m["path"].startswith(".git/") for m in found["matches"])
    narrowed = structured(
        await client.call_tool(
            "search_files", {"pattern": "MISSING", "under": "iteration_001", "ignore_case": True}
        )
    )
    assert [m["path"] for m in narrowed["matches"]] == ["iteration_001/reward2.py"]


async def test_get_lineage_shows_branches_commits_and_the_candidates_each_commit_holds(client, run):
    lineage = structured(await client.call_tool("get_lineage", {}))
    assert lineage["bootstrap_sha"] == run.bootstrap
    assert set(lineage["branches"]) == {"main", "explore/first"}
    round1 = next(c for c in lineage["commits"] if c["commit"] == run.round1_commit)
    assert round1["round"] == 1
    assert round1["heads"] == ["explore/first"]
    assert {(c["file"], c["score"]) for c in round1["candidates"]} == {
        ("iteration_001/reward1.py", 0.5),
        ("iteration_001/reward2.py", None),
    }


async def test_diff_compares_branches_and_the_working_tree(client, run):
    between = structured(await client.call_tool("diff", {"base": "main", "head": "explore/first"}))
    assert "iteration_001/reward2.py" in between["files"]
    assert "+def compute_reward" in between["diff"]
    (run.layout.iteration_dir(1) / "reward1.py").write_text(GOOD_REWARD + "# tuned\n")
    working = structured(
        await client.call_tool("diff", {"base": run.round1_commit[:10], "path": "iteration_001"})
    )
    assert working["head"] == "working tree"
    assert "+# tuned" in working["diff"]


def git_state(run) -> tuple[str, bytes]:
    """What `git status` says and the bytes of the workspace's index: a diff must change neither."""
    status = subprocess.run(
        ["git", "--no-optional-locks", "status", "--porcelain", "--untracked-files=all"],
        cwd=run.layout.workspace,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return status, (run.layout.workspace / ".git" / "index").read_bytes()


async def test_diff_alone_shows_this_rounds_uncommitted_work_new_files_included(client, run):
    structured(await client.call_tool("write_candidate", {"index": 1, "code": GOOD_REWARD}))
    structured(await client.call_tool("write_analysis", {"text": "reward1: distance.\n"}))
    before = git_state(run)
    for arguments in ({}, {"base": "HEAD"}):
        shown = structured(await client.call_tool("diff", arguments))
        assert (shown["base"], shown["head"]) == ("HEAD", "working tree")
        assert set(shown["files"]) == {"analysis.md", "iteration_003/reward1.py"}
        assert "new file mode" in shown["diff"]
        assert "+def compute_reward" in shown["diff"]
    against_main = structured(await client.call_tool("diff", {"base": "main", "path": "iteration_003"}))
    assert against_main["files"] == ["iteration_003/reward1.py"]
    assert git_state(run) == before  # the agent's index and status are untouched
    (run.layout.workspace / ".arbo" / "note.txt").write_text("ignored by .gitignore\n")
    assert ".arbo/note.txt" not in structured(await client.call_tool("diff", {}))["files"]


async def test_list_files_lists_the_workspace_committed_or_not_without_git_or_links(client, run, tmp_path):
    structured(await client.call_tool("write_candidate", {"index": 2, "code": GOOD_REWARD}))
    (tmp_path / "secret.txt").write_text("s3cr3t\n")
    (run.layout.workspace / "leak.txt").symlink_to(tmp_path / "secret.txt")
    listed = structured(await client.call_tool("list_files", {}))
    paths = [f["path"] for f in listed["files"]]
    assert paths == sorted(paths)
    assert {"env.py", "TASK.md", "iteration_001/reward1.py", "iteration_003/reward2.py"} <= set(paths)
    assert not [p for p in paths if p.startswith(".git/") or p == "leak.txt"]
    assert listed["links_skipped"] == 1
    sizes = {f["path"]: f["bytes"] for f in listed["files"]}
    assert sizes["iteration_003/reward2.py"] == len(GOOD_REWARD.encode())
    by_name = structured(await client.call_tool("list_files", {"pattern": "reward*.py"}))
    assert [f["path"] for f in by_name["files"]] == [
        "iteration_001/reward1.py",
        "iteration_001/reward2.py",
        "iteration_003/reward2.py",
    ]
    by_path = structured(await client.call_tool("list_files", {"pattern": "iteration_003/*", "limit": 1}))
    assert (by_path["total"], by_path["truncated"]) == (1, False)
    first = structured(await client.call_tool("list_files", {"under": "iteration_001", "limit": 1}))
    assert (first["total"], first["truncated"], len(first["files"])) == (2, True, 1)
    rest = structured(
        await client.call_tool("list_files", {"under": "iteration_001", "cursor": first["next_cursor"]})
    )
    assert [f["path"] for f in first["files"] + rest["files"]] == [
        "iteration_001/reward1.py",
        "iteration_001/reward2.py",
    ]
    for under, words in ((".git", "Git's own data"), ("leak.txt", "leads outside"), ("none", "does not")):
        assert words in error_text(await client.call_tool("list_files", {"under": under})), under


async def test_an_exploit_round_merges_the_probe_writes_and_commits_once(client, run):
    assert structured(await client.call_tool("checkout", {"branch": "main"}))["branch"] == "main"
    merged = structured(await client.call_tool("merge", {"branch": "explore/first"}))
    assert merged["merged"] == "explore/first"
    write = structured(await client.call_tool("write_candidate", {"index": 1, "code": GOOD_REWARD}))
    assert write == {"path": "iteration_003/reward1.py", "bytes": len(GOOD_REWARD), "replaced": False}
    again = structured(await client.call_tool("write_candidate", {"index": 1, "code": GOOD_REWARD + "\n"}))
    assert again["replaced"] is True
    structured(await client.call_tool("write_candidate", {"index": 3, "code": CRASHING_REWARD}))
    structured(await client.call_tool("write_analysis", {"text": "# Round 3\n\nreward1: tuned.\n"}))

    commit = structured(await client.call_tool("commit_round", {"message": "tune the distance term"}))
    assert commit["branch"] == "main"
    assert commit["files"] == ["analysis.md", "iteration_003/reward1.py", "iteration_003/reward3.py"]
    assert round_json(run)["state"] == "evaluating"
    with WorkspaceRepo(run.layout) as repo:
        assert repo.head_sha() == commit["commit"]
        assert repo.read_file_at(commit["commit"], "iteration_003/reward1.py") == GOOD_REWARD + "\n"

    twice = await client.call_tool("commit_round", {})
    assert "commit_round" in error_text(twice)
    late = await client.call_tool("write_candidate", {"index": 2, "code": GOOD_REWARD})
    assert "only while a round is proposing" in error_text(late)


async def test_commit_round_is_refused_a_second_time_even_after_the_host_reopens_the_round(client, run):
    await client.call_tool("checkout", {"branch": "main"})
    structured(await client.call_tool("write_candidate", {"index": 1, "code": GOOD_REWARD}))
    structured(await client.call_tool("commit_round", {}))
    write_round(run.layout, run.round().model_copy(update={"state": "proposing"}))
    structured(await client.call_tool("write_candidate", {"index": 2, "code": GOOD_REWARD}))
    refused = await client.call_tool("commit_round", {})
    assert "already has its one commit" in error_text(refused)


async def test_commit_round_without_a_candidate_is_refused(client):
    refused = await client.call_tool("commit_round", {})
    assert "write at least one with write_candidate" in error_text(refused)


async def test_an_explore_round_starts_a_new_branch_from_the_bootstrap_commit(client, run):
    created = structured(await client.call_tool("checkout", {"branch": "explore/sparse-distance"}))
    assert created == {"branch": "explore/sparse-distance", "created": True, "head": run.bootstrap}
    assert not run.layout.iteration_dir(1).exists()
    back = structured(await client.call_tool("checkout", {"branch": "explore/first"}))
    assert back["created"] is False
    assert back["head"] == run.round1_commit


async def test_wait_for_next_round_times_out_when_the_host_publishes_nothing(client):
    result = structured(await client.call_tool("wait_for_next_round", {"timeout_seconds": 0.3}))
    assert (result["advanced"], result["round"], result["state"], result["finished"]) == (
        False,
        3,
        "proposing",
        False,
    )
    assert 0.3 <= result["waited_seconds"] < 5


async def test_wait_for_next_round_returns_the_round_published_after_the_one_committed(client, run):
    run.publish_next_round()
    result = structured(
        await client.call_tool("wait_for_next_round", {"after_round": 3, "timeout_seconds": 10})
    )
    assert (result["advanced"], result["round"], result["state"]) == (True, 4, "proposing")
    assert structured(await client.call_tool("get_round", {}))["candidate_dir"] == "iteration_004"


async def test_the_resources_serve_the_round_the_task_and_the_observations(client, run):
    listed = {str(r.uri) for r in (await client.list_resources()).resources}
    assert listed == {"arbo://round/current", "arbo://task", "arbo://observations"}
    current = json.loads(resource_text(await client.read_resource("arbo://round/current")))
    assert current["round"] == 3
    assert "toy-reach" in resource_text(await client.read_resource("arbo://task"))
    lines = resource_text(await client.read_resource("arbo://observations")).splitlines()
    assert [json.loads(line)["round"] for line in lines] == [1, 2]


async def test_the_candidate_templates_serve_code_curves_and_traceback(client):
    templates = {t.uri_template for t in (await client.list_resource_templates()).resource_templates}
    assert templates == {
        "arbo://candidates/{round}/{file}/code",
        "arbo://candidates/{round}/{file}/curves",
        "arbo://candidates/{round}/{file}/traceback",
    }
    code = resource_text(await client.read_resource("arbo://candidates/1/reward1.py/code"))
    assert code == GOOD_REWARD
    curves = json.loads(resource_text(await client.read_resource("arbo://candidates/1/reward1.py/curves")))
    assert len(curves["gpt_reward"]["values"]) == CURVE_POINTS
    traceback = resource_text(await client.read_resource("arbo://candidates/1/reward2.py/traceback"))
    assert traceback.startswith("exception: KeyError")


async def test_the_reward_design_prompt_holds_the_instruction_task_and_steering_prompt(client):
    prompts = (await client.list_prompts()).prompts
    assert [p.name for p in prompts] == ["reward_design"]
    text = (await client.get_prompt("reward_design")).messages[0].content.text
    assert "# Reward design: round 3" in text
    assert "`success_rate`" in text
    assert "# Task: toy-reach" in text
    assert "search_mode: exploit" in text


async def test_history_answers_follow_the_mirror_when_the_host_rewrites_it(client, run):
    before = structured(await client.call_tool("list_rounds", {}))
    assert before["total"] == 2
    mirror = run.layout.mirror
    mirror.chmod(0o644)
    mirror.write_text("")
    os.utime(mirror, ns=(1, 1))
    assert structured(await client.call_tool("list_rounds", {}))["total"] == 0


async def test_read_file_pages_a_long_file_and_says_it_truncated(client, run):
    (run.layout.workspace / "notes.txt").write_text("".join(f"line {i}\n" for i in range(1, 2501)))
    first = structured(await client.call_tool("read_file", {"path": "notes.txt"}))
    assert (first["end_line"], first["total_lines"], first["truncated"]) == (2000, 2500, True)
    rest = structured(await client.call_tool("read_file", {"path": "notes.txt", "start_line": 2001}))
    assert (rest["start_line"], rest["end_line"], rest["truncated"]) == (2001, 2500, False)
    assert rest["text"].startswith("line 2001\n")


async def test_a_stopped_candidate_is_shown_as_stopped_in_every_tool_that_lists_candidates(client, run):
    from arbo_mcp.workspace import CandidateRecord, Observation, ObservationLog, Raw

    stopped = CandidateRecord(
        file="iteration_003/reward1.py", score=0.8, code_sha="e" * 64, seconds=3.0, trained=1024, cpu_seconds=4.0,
        stopped_at=1024, stop_rule="halving",
        stop_reason="best 0.8 at 50% of training is below the halving cut 0.95 (the 1 best of 2 go on) by more than the margin 0.1",
    )  # fmt: skip
    trained = CandidateRecord(
        file="iteration_003/reward2.py", score=0.3, code_sha="f" * 64, seconds=6.0, trained=2048
    )
    log = ObservationLog(run.layout.observations)
    log.append(
        Observation(
            round=3, mode="exploit", decision="rejected", reward=0.3, commit=run.round1_commit, branch="main",
            parent=run.round1_commit, samples_used=4, attempts_used=3, raw=Raw(candidates=[stopped, trained]),
        )
    )  # fmt: skip
    log.mirror_to(run.layout.mirror)
    rows = structured(await client.call_tool("list_candidates", {"round": 3}))["candidates"]
    assert rows == [
        {"round": 3, "file": "iteration_003/reward1.py", "score": 0.8, "failure": None, "stopped_at": 1024},
        {"round": 3, "file": "iteration_003/reward2.py", "score": 0.3, "failure": None, "stopped_at": None},
    ]
    asked = structured(
        await client.call_tool("list_candidates", {"round": 3, "fields": ["file", "trained", "stop_reason"]})
    )
    assert asked["candidates"][0] == {
        "file": stopped.file,
        "trained": 1024,
        "stop_reason": stopped.stop_reason,
    }
    detail = structured(await client.call_tool("get_candidate", {"file": stopped.file}))
    assert (detail["stopped_at"], detail["stop_rule"], detail["stop_reason"]) == (
        1024,
        "halving",
        stopped.stop_reason,
    )
    assert (detail["trained"], detail["cpu_seconds"]) == (1024, 4.0)
    third = structured(await client.call_tool("list_rounds", {}))["rounds"][-1]
    assert (third["stopped"], third["best_score"], third["best_file"]) == (1, 0.3, "iteration_003/reward2.py")
    summary = structured(await client.call_tool("get_round", {}))["last_round"]
    assert [c["stopped_at"] for c in summary["candidates"]] == [1024, None]
    assert summary["best_score"] == 0.3
