"""The MCP server under each ablation switch, through a real client session: what it serves and how
the served tools behave, and where it learns its variant from."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest
from ablation_fixtures import variant_run
from mcp import Client
from server_fixtures import GOOD_REWARD, error_text, resource_text, structured

from arbo_mcp.server import build_server
from arbo_mcp.server.cli import served_variant
from arbo_mcp.workspace import WorkspaceRepo
from arbo_mcp.workspace.variants import VariantError

pytestmark = pytest.mark.anyio

FULL_TOOLS = {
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
HISTORY_TOOLS = {
    "list_rounds",
    "list_candidates",
    "get_candidate",
    "get_curves",
    "get_traceback",
    "get_trajectories",
}
SERVED = {
    "full": FULL_TOOLS,
    "no-belief": FULL_TOOLS - {"write_analysis"},
    "no-observations": FULL_TOOLS - HISTORY_TOOLS,
    "retrieval-embed": FULL_TOOLS - HISTORY_TOOLS | {"retrieve_history"},
    "retrieval-ga": FULL_TOOLS - HISTORY_TOOLS | {"retrieve_history"},
    "none": FULL_TOOLS - HISTORY_TOOLS - {"write_analysis"},
}
ALL_RESOURCES = {"arbo://round/current", "arbo://task", "arbo://observations"}
CANDIDATE_TEMPLATES = {
    "arbo://candidates/{round}/{file}/code",
    "arbo://candidates/{round}/{file}/curves",
    "arbo://candidates/{round}/{file}/traceback",
}
RESOURCES = {
    "full": (ALL_RESOURCES, CANDIDATE_TEMPLATES),
    "no-belief": (ALL_RESOURCES, CANDIDATE_TEMPLATES),
    "no-observations": ({"arbo://round/current", "arbo://task"}, set()),
    "retrieval-embed": ({"arbo://round/current", "arbo://task"}, set()),
    "retrieval-ga": ({"arbo://round/current", "arbo://task"}, set()),
    "none": ({"arbo://round/current", "arbo://task"}, set()),
}


async def served(run) -> dict:
    async with Client(build_server(run.root)) as client:
        tools = {t.name: t for t in (await client.list_tools()).tools}
        resources = {str(r.uri) for r in (await client.list_resources()).resources}
        templates = {t.uri_template for t in (await client.list_resource_templates()).resource_templates}
        prompts = [p.name for p in (await client.list_prompts()).prompts]
        prompt = (await client.get_prompt("reward_design")).messages[0].content.text
        instructions = client.instructions
    return {
        "tools": tools,
        "resources": resources,
        "templates": templates,
        "prompts": prompts,
        "prompt": prompt,
        "instructions": instructions,
    }


@pytest.mark.parametrize("schedule", ["alternating", "explore-only", "exploit-only", "none"])
@pytest.mark.parametrize("history", list(SERVED))
async def test_each_variant_serves_exactly_its_tools_resources_and_prompt(tmp_path, history, schedule):
    offer = await served(variant_run(tmp_path / "run", history, schedule))
    assert set(offer["tools"]) == SERVED[history]
    assert (offer["resources"], offer["templates"]) == RESOURCES[history]
    assert offer["prompts"] == ["reward_design"]
    for tool in offer["tools"].values():
        assert tool.output_schema is not None, tool.name
        assert tool.description, tool.name
    mentioned = set(re.findall(r"[a-z]+(?:_[a-z]+)+", offer["instructions"]))
    assert mentioned <= SERVED[history] | {"reward_design"}, mentioned - SERVED[history]


@pytest.mark.parametrize("schedule", ["alternating", "none"])
@pytest.mark.parametrize("history", list(SERVED))
async def test_a_task_that_records_no_trajectories_neither_offers_nor_mentions_get_trajectories(
    tmp_path, history, schedule
):
    offer = await served(variant_run(tmp_path / "run", history, schedule, trajectories=False))
    assert set(offer["tools"]) == SERVED[history] - {"get_trajectories"}
    for text in (offer["prompt"], offer["instructions"], *(t.description for t in offer["tools"].values())):
        assert "get_trajectories" not in text


@pytest.mark.parametrize("history", list(SERVED))
async def test_the_prompt_names_exactly_the_tools_the_variant_serves(tmp_path, history):
    offer = await served(variant_run(tmp_path / "run", history))
    text = offer["prompt"]
    for name in FULL_TOOLS | {"retrieve_history"}:
        assert (f"`{name}`" in text) == (name in SERVED[history]), name
    assert "search_mode: exploit" in text


async def test_no_belief_drops_the_analysis_from_the_prompt_and_the_commit(tmp_path):
    run = variant_run(tmp_path / "run", "no-belief")
    offer = await served(run)
    assert "analysis.md" not in offer["prompt"]
    assert offer["tools"]["commit_round"].input_schema.get("properties", {}) == {}
    async with Client(build_server(run.root)) as client:
        structured(await client.call_tool("checkout", {"branch": "main"}))
        (run.layout.workspace / "analysis.md").write_text("notes an agent left with its own shell\n")
        structured(await client.call_tool("write_candidate", {"index": 1, "code": GOOD_REWARD}))
        done = structured(await client.call_tool("commit_round", {}))
    assert done["files"] == ["iteration_003/reward1.py"]
    with WorkspaceRepo(run.layout) as repo:
        (commit,) = [c for c in repo.lineage().commits if c.sha == done["commit"]]
    assert commit.subject == "Round 3: candidates"


async def test_the_full_method_still_commits_the_analysis_with_its_message(tmp_path):
    run = variant_run(tmp_path / "run", "full")
    async with Client(build_server(run.root)) as client:
        structured(await client.call_tool("checkout", {"branch": "main"}))
        structured(await client.call_tool("write_candidate", {"index": 1, "code": GOOD_REWARD}))
        structured(await client.call_tool("write_analysis", {"text": "reward1: distance only.\n"}))
        done = structured(await client.call_tool("commit_round", {"message": "distance"}))
    assert done["files"] == ["analysis.md", "iteration_003/reward1.py"]


@pytest.mark.parametrize("history", ["no-observations", "retrieval-embed", "retrieval-ga"])
async def test_restricted_histories_show_the_lineage_without_scores(tmp_path, history):
    run = variant_run(tmp_path / "run", history)
    async with Client(build_server(run.root)) as client:
        lineage = structured(await client.call_tool("get_lineage", {}))
    by_sha = {c["commit"]: c for c in lineage["commits"]}
    assert by_sha[run.round1_commit]["round"] == 1
    assert all(c["candidates"] == [] for c in lineage["commits"])
    assert "explore/first" in lineage["branches"]


async def test_the_full_lineage_shows_each_commits_scores(tmp_path):
    run = variant_run(tmp_path / "run", "full")
    async with Client(build_server(run.root)) as client:
        lineage = structured(await client.call_tool("get_lineage", {}))
    (commit,) = [c for c in lineage["commits"] if c["commit"] == run.round1_commit]
    assert [c["score"] for c in commit["candidates"]] == [0.5, None]


@pytest.mark.parametrize("history", ["retrieval-embed", "retrieval-ga"])
async def test_the_retrieval_histories_keep_the_mirror_out_of_every_read_tool(tmp_path, history):
    run = variant_run(tmp_path / "run", history)
    assert run.layout.mirror.exists()  # the server's corpus, never the agent's file
    async with Client(build_server(run.root)) as client:
        for call in (
            ("read_file", {"path": ".arbo_history/observations.jsonl"}),
            ("read_file", {"path": "./.ARBO_HISTORY/observations.jsonl"}),
            ("search_files", {"pattern": "score", "under": ".arbo_history"}),
            ("diff", {"base": "main", "path": ".arbo_history/observations.jsonl"}),
        ):
            assert "retrieve_history" in error_text(await client.call_tool(*call)), call
        found = structured(await client.call_tool("search_files", {"pattern": "KeyError"}))
        assert all(not m["path"].startswith(".arbo_history") for m in found["matches"])
        (run.layout.workspace / "link").symlink_to(".arbo_history")
        refused = error_text(await client.call_tool("read_file", {"path": "link/observations.jsonl"}))
        assert "retrieve_history" in refused


async def test_a_link_to_the_mirror_is_refused_by_its_target(tmp_path):
    run = variant_run(tmp_path / "run", "retrieval-ga")
    (run.layout.workspace / "copy.jsonl").symlink_to(run.layout.mirror)
    async with Client(build_server(run.root)) as client:
        assert "retrieve_history" in error_text(await client.call_tool("read_file", {"path": "copy.jsonl"}))


async def test_without_a_schedule_checkout_takes_any_branch_and_merge_any_into_the_current(tmp_path):
    run = variant_run(tmp_path / "run", "full", "none")
    offer = await served(run)
    assert "no branch rules" in offer["tools"]["checkout"].description
    assert "search_mode" not in offer["prompt"]
    assert "explore/" not in offer["prompt"]
    assert "wait_for_next_round" in offer["prompt"]
    async with Client(build_server(run.root)) as client:
        made = structured(await client.call_tool("checkout", {"branch": "ideas/bonus-v2"}))
        assert (made["created"], made["head"]) == (True, run.round1_commit)  # from HEAD, not bootstrap
        assert structured(await client.call_tool("checkout", {"branch": "main"}))["created"] is False
        merged = structured(await client.call_tool("merge", {"branch": "ideas/bonus-v2"}))
        assert merged["merged"] == "ideas/bonus-v2"
        structured(await client.call_tool("checkout", {"branch": "try.2"}))
        with WorkspaceRepo(run.layout) as repo:
            assert repo.branch_heads()["try.2"] == merged["commit"]
        for name in ("HEAD", "a..b", "refs/heads/x", "-x", "x.lock", "x" * 101):
            assert "Branches are plain names" in error_text(
                await client.call_tool("checkout", {"branch": name})
            ), name
        compared = structured(
            await client.call_tool("diff", {"base": run.bootstrap, "head": "ideas/bonus-v2"})
        )
        assert "iteration_001/reward1.py" in compared["files"]


async def test_with_a_schedule_checkout_keeps_the_branch_discipline(tmp_path):
    run = variant_run(tmp_path / "run", "full", "explore-only")
    async with Client(build_server(run.root)) as client:
        refused = error_text(await client.call_tool("checkout", {"branch": "ideas/bonus-v2"}))
    assert "explore/<name>" in refused


async def test_without_a_schedule_commit_round_hands_over_a_folder_the_agent_committed_itself(tmp_path):
    run = variant_run(tmp_path / "run", "full", "none")
    folder = run.layout.iteration_dir(3)
    folder.mkdir()
    (folder / "reward1.py").write_text(GOOD_REWARD)
    with WorkspaceRepo(run.layout) as repo:
        sha = repo.commit("my own commit", ["iteration_003"])
    async with Client(build_server(run.root)) as client:
        done = structured(await client.call_tool("commit_round", {}))
    assert (done["commit"], done["state"]) == (sha, "evaluating")


async def test_no_observations_serves_the_last_round_in_the_round_resource(tmp_path):
    run = variant_run(tmp_path / "run", "no-observations")
    async with Client(build_server(run.root)) as client:
        state = structured(await client.call_tool("get_round", {}))
        resource = json.loads(resource_text(await client.read_resource("arbo://round/current")))
        refused = error_text(
            await client.call_tool("read_file", {"path": ".arbo_history/observations.jsonl"})
        )
    assert state["last_round"]["round"] == 2
    assert state["last_round"]["decision"] == "no_commit"
    assert resource["last_round"] == state["last_round"]
    assert state["incumbent"]["file"] == "iteration_001/reward1.py"
    assert "last_round" in refused


# Where the server learns its variant


async def test_a_bare_run_path_serves_the_variant_run_toml_records(tmp_path):
    run = variant_run(tmp_path / "run", "no-observations", "none")
    offer = await served(run)
    assert set(offer["tools"]) == SERVED["no-observations"]


async def test_no_workspace_file_widens_the_tools(tmp_path):
    run = variant_run(tmp_path / "run", "no-observations")
    workspace = run.layout.workspace
    (workspace / "run.toml").write_text('history = "full"\n[schedule]\nkind = "alternating"\n')
    (workspace / ".arbo" / "variant").write_text("full\n")
    analysis = workspace / "analysis.md"
    analysis.write_text('history = "full"\n')
    offer = await served(run)
    assert set(offer["tools"]) == SERVED["no-observations"]


def test_the_server_flags_must_agree_with_a_readable_run_toml(tmp_path):
    run = variant_run(tmp_path / "run", "no-observations")
    assert served_variant(run.root, None, None).history == "no-observations"
    assert served_variant(run.root, "no-observations", "alternating").history == "no-observations"
    with pytest.raises(VariantError, match="records history no-observations"):
        served_variant(run.root, "full", None)
    run.layout.run_toml.unlink()
    assert served_variant(run.root, "retrieval-ga", "none").retriever == "ga"
    assert served_variant(run.root, None, None).history == "full"


def test_the_stdio_server_refuses_flags_that_widen_its_run(tmp_path):
    run = variant_run(tmp_path / "run", "no-observations")
    done = subprocess.run(
        [sys.executable, "-m", "arbo_mcp.server.cli", "--run", str(run.root), "--history", "full"],
        capture_output=True,
        text=True,
        timeout=60,
        stdin=subprocess.DEVNULL,
    )
    assert done.returncode == 2
    assert "records history no-observations" in done.stderr


async def test_the_stdio_server_serves_the_variant_its_flags_name(tmp_path):
    from mcp import StdioServerParameters

    run = variant_run(tmp_path / "run", "retrieval-embed")
    run.layout.run_toml.unlink()  # as inside a sandbox that shows the agent only the workspace
    command = [sys.executable, "-m", "arbo_mcp.server.cli", "--run", str(run.root)]
    params = StdioServerParameters(
        command=command[0], args=[*command[1:], "--history", "retrieval-embed", "--schedule", "none"]
    )
    async with Client(params) as client:
        names = {t.name for t in (await client.list_tools()).tools}
        checkout = next(t for t in (await client.list_tools()).tools if t.name == "checkout")
    assert names == SERVED["retrieval-embed"]
    assert "no branch rules" in checkout.description


def launch_config(variant_history: str, schedule: str, agent: str, **extra):
    from arbo_mcp.host.runconfig import RunConfig
    from arbo_mcp.host.schedule import ScheduleConfig

    return RunConfig(
        run_id="r", task="reacher", budget=4, max_attempts=8, n_max=2, agent=agent,
        history=variant_history, schedule=ScheduleConfig(kind=schedule), **extra,
    )  # fmt: skip


@pytest.mark.parametrize("agent", ["scripted", "openai"])
def test_the_hosts_launch_of_our_proposers_starts_the_server_with_the_runs_switches(tmp_path, agent):
    from arbo_mcp.host.agents import build_launch

    extra = {"base_url": "http://127.0.0.1:1/v1", "model": "m"} if agent == "openai" else {}
    config = launch_config("retrieval-ga", "none", agent, **extra)
    launch = build_launch(
        config, tmp_path, tmp_path / "workspace", "prompt", tmp_path / "s", tmp_path / "ref.py"
    )
    command = launch.argv[launch.argv.index("--server-command") + 1]
    assert command.endswith("-m arbo_mcp.server.cli --history retrieval-ga --schedule none")
    assert "--session" in launch.argv
    per_round = build_launch(
        launch_config("no-belief", "alternating", agent, **extra),
        tmp_path, tmp_path / "workspace", "prompt", tmp_path / "s", tmp_path / "ref.py",
    )  # fmt: skip
    assert "--session" not in per_round.argv
    assert (
        "--history no-belief --schedule alternating"
        in per_round.argv[per_round.argv.index("--server-command") + 1]
    )


def test_the_mcp_configs_the_host_writes_carry_the_runs_switches(tmp_path):
    from arbo_mcp.host.agents import build_launch

    config = launch_config("no-observations", "explore-only", "claude")
    build_launch(
        config, tmp_path, tmp_path / "workspace", "prompt", tmp_path / "scratch", tmp_path / "ref.py"
    )
    server = json.loads((tmp_path / "scratch" / "mcp.json").read_text())["mcpServers"]["arbo"]
    assert server["args"][-6:] == [
        "--history",
        "no-observations",
        "--schedule",
        "explore-only",
        "--run",
        str(tmp_path),
    ]


async def test_arbo_serve_and_the_mcp_config_it_prints_start_the_server_with_the_runs_switches(tmp_path):
    from mcp import StdioServerParameters

    run = variant_run(tmp_path / "run", "retrieval-embed", "none")
    printed = subprocess.run(
        [sys.executable, "-m", "arbo_mcp.cli", "mcp-config", "--client", "claude", "--run", str(run.root)],
        capture_output=True, text=True, timeout=60, check=True,
    ).stdout  # fmt: skip
    entry = json.loads(printed)["mcpServers"]["arbo"]
    assert entry["args"][-3:] == ["serve", "--run", str(run.root)]
    # `arbo serve` reads run.toml and hands the server its switches: in the sandbox the server itself
    # sees only the workspace, so the tools it serves are the flags' doing.
    async with Client(StdioServerParameters(command=entry["command"], args=entry["args"])) as client:
        tools = (await client.list_tools()).tools
    assert {t.name for t in tools} == SERVED["retrieval-embed"]
    assert "no branch rules" in next(t for t in tools if t.name == "checkout").description
