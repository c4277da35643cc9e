"""The real `codex exec` plays a round through the arbo MCP server, its model a local stand-in.

Codex reaches the stand-in (tests/responses_server.py, a real HTTP server speaking the Responses API)
as a custom model provider named with `--agent-arg -c ...`; the key reaches Codex only through
`--agent-env`. Everything between is real: the launcher, Codex's MCP client, our stdio server, git,
and (in the `arbo run` test) the oracle training the committed candidate.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

from arbo_mcp.host.agents import AgentView, agent_env, agent_sandbox, build_launch, find_cli, run_agent
from arbo_mcp.host.runconfig import RunConfig
from tests.test_host_loop import SEARCH, arbo_run, assert_records_agree, observations

CODEX = find_cli("codex")
pytestmark = pytest.mark.skipif(
    CODEX is None, reason="the codex CLI is not installed: run `make agent-clis` (npm @openai/codex)"
)

RESPONSES_SERVER = Path(__file__).with_name("responses_server.py")
KEY_VAR, KEY = "STANDIN_API_KEY", "sk-standin-0123"
MODEL = "standin-1"  # not in Codex's catalog: it offers the arbo tools up front
ROUND_STEPS = ["round", "checkout", "write", "analysis", "commit", "done"]


@dataclass
class Standin:
    url: str
    record: Path

    def requests(self) -> list[dict]:
        return [json.loads(line) for line in self.record.read_text().splitlines()]

    def usage_sums(self) -> tuple[int, int]:
        usages = [r["usage"] for r in self.requests() if r["status"] == 200]
        return sum(u["input_tokens"] for u in usages), sum(u["output_tokens"] for u in usages)


@pytest.fixture
def standin(stand_in):
    port, record = stand_in(RESPONSES_SERVER)
    return Standin(f"http://127.0.0.1:{port}/v1", record)


def provider_args(url: str) -> list[str]:
    """`--agent-arg` values pointing Codex at `url` as the model provider `standin`."""
    settings = [
        'model_provider="standin"',
        'model_providers.standin.name="standin"',
        f'model_providers.standin.base_url="{url}"',
        'model_providers.standin.wire_api="responses"',
        f'model_providers.standin.env_key="{KEY_VAR}"',
    ]
    return [arg for setting in settings for arg in ("-c", setting)]


def assert_codex_spoke_the_responses_api(requests: list[dict], model: str) -> None:
    assert [(r["method"], r["path"], r["status"]) for r in requests] == [
        ("POST", "/v1/responses", 200)
    ] * len(requests)
    assert {r["headers"]["authorization"] for r in requests} == {f"Bearer {KEY}"}
    assert all(r["request"]["stream"] is True and r["request"]["model"] == model for r in requests)


@pytest.mark.mujoco
def test_arbo_run_with_codex_over_a_responses_endpoint_commits_a_round_and_counts_its_tokens(
    tmp_path: Path, standin: Standin, monkeypatch
):
    monkeypatch.setenv(KEY_VAR, KEY)
    agent_args = [f"--agent-arg={arg}" for arg in provider_args(standin.url)]
    done = arbo_run(
        *SEARCH[:-6], "--budget", "1", "--n-max", "1", "--max-attempts", "1", "--agent", "codex",
        "--model", MODEL, "--agent-env", KEY_VAR, *agent_args, "--round-timeout", "120",
        "--runs-dir", str(tmp_path), "--run-id", "codex",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    log = (tmp_path / "codex" / "host" / "logs" / "round_001.log").read_text()
    requests = standin.requests()
    assert [r["step"] for r in requests] == ROUND_STEPS, log[-3000:]
    assert_codex_spoke_the_responses_api(requests, MODEL)
    (line,) = observations(tmp_path / "codex")
    assert line["decision"] in ("accepted", "rejected")
    assert line["branch"] == "explore/distance"
    assert [c["file"] for c in line["raw"]["candidates"]] == ["iteration_001/reward1.py"]
    prompt, completion = standin.usage_sums()
    assert line["tokens"] == {"prompt_tokens": prompt, "completion_tokens": completion}
    # The stand-in reported cached input too: Codex counts it inside input_tokens, as the API does.
    assert sum(r["usage"]["input_tokens_details"]["cached_tokens"] for r in requests) > 0
    # The host's own record of the command: the provider arguments, then the prompt on stdin.
    words = shlex.split(log.splitlines()[0].removeprefix("$ ").split(" && ", 1)[1])
    assert words[0].startswith("CODEX_HOME=")
    assert words[2:4] == ["exec", "--json"]
    assert words[words.index("--model") + 1] == MODEL
    prompt_file = tmp_path / "codex" / "host" / "logs" / "round_001.prompt.md"
    assert words[-3 - len(agent_args) :] == [*provider_args(standin.url), "-", "<", str(prompt_file)]
    assert KEY not in log  # the key reached Codex through its environment, never its command line
    assert_records_agree(tmp_path / "codex")


# How Codex 0.171.0 presents deferred MCP tools to a model of its own catalog, by the model's metadata:
# found with the tool `tool_search` (plain function tools), or called from JavaScript that the tool
# `exec` runs (code mode, as most of the catalog's models take their tools).
PRESENTATIONS = {
    "tool_search": lambda m: m.get("supports_search_tool") and not m.get("tool_mode"),
    "code_mode": lambda m: m.get("tool_mode") == "code_mode_only",
}


def catalog_model(home: Path, presentation: str) -> str:
    listed = subprocess.run(
        [str(CODEX), "debug", "models"], env={**os.environ, "CODEX_HOME": str(home)},
        capture_output=True, text=True, timeout=60, check=True,
    )  # fmt: skip
    models = json.loads(listed.stdout)["models"]
    fits = [m["slug"] for m in models if PRESENTATIONS[presentation](m)]
    assert fits, f"no model of Codex's catalog takes its tools by {presentation}"
    return fits[0]


@pytest.mark.parametrize("presentation", sorted(PRESENTATIONS))
def test_codex_catalog_models_reach_the_deferred_arbo_tools_and_commit_the_round(
    tmp_path: Path, standin: Standin, monkeypatch, presentation: str
):
    from tests.server_fixtures import build_run

    run = build_run(tmp_path / "run")
    (tmp_path / "home").mkdir()
    model = catalog_model(tmp_path / "home", presentation)
    config = RunConfig(
        run_id="standin", task="reacher", budget=1, max_attempts=1, n_max=1, agent="codex", model=model,
        agent_args=provider_args(standin.url),
    )  # fmt: skip
    prompt = "Play the published round with the arbo tools."
    prompt_file = tmp_path / "prompt.md"
    prompt_file.write_text(prompt)
    launch = build_launch(config, run.root, run.root / "workspace", prompt, tmp_path / "scratch", Path())
    monkeypatch.setenv(KEY_VAR, KEY)
    outcome = run_agent(
        launch,
        prompt_file=prompt_file,
        log_file=tmp_path / "codex.log",
        timeout=120,
        env=agent_env(dict(os.environ), [KEY_VAR], {"ARBO_RUN": str(run.root)}),
        view=AgentView(run.root, run.root / "workspace", Path.home())
        if agent_sandbox.probe().isolation == "bwrap"
        else None,
    )
    log = (tmp_path / "codex.log").read_text()
    requests = standin.requests()
    searched = ["search"] if presentation == "tool_search" else []
    assert (outcome.returncode, [r["step"] for r in requests]) == (0, [*searched, *ROUND_STEPS]), log[-3000:]
    assert_codex_spoke_the_responses_api(requests, model)
    calls = [r["output"][0] for r in requests[len(searched) : -1]]
    if presentation == "tool_search":
        first_tools = {t.get("name") or t["type"] for t in requests[0]["request"]["tools"]}
        assert "tool_search" in first_tools
        assert "mcp__arbo" not in first_tools  # deferred: found only by searching
        (found,) = [i for i in requests[1]["request"]["input"] if i["type"] == "tool_search_output"]
        assert [t["name"] for t in found["tools"]] == ["mcp__arbo"]
        assert {(c["type"], c["namespace"]) for c in calls} == {("function_call", "mcp__arbo")}
    else:
        assert {(c["type"], c["name"]) for c in calls} == {("custom_tool_call", "exec")}
        assert all("await tools.mcp__arbo__" in c["input"] for c in calls)
    assert run.round().state == "evaluating"  # commit_round took the round
