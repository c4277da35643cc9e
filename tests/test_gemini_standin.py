"""A real Gemini CLI plays one round through the arbo server, against a local stand-in for the Gemini
API (tests/gemini_server.py): the launcher's flags, trust, settings and tool names as the CLI takes them."""

from __future__ import annotations

import json
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest

from arbo_mcp.host.agents import find_cli, parse_usage
from arbo_mcp.shared import TokenUsage
from tests.chat_server import CANDIDATE
from tests.test_host_loop import SEARCH, arbo_run, assert_records_agree, observations

GEMINI_SERVER = Path(__file__).with_name("gemini_server.py")
KEY = "standin-key-3f9a"
PREFIX = "mcp_arbo_"


@dataclass
class GeminiStandIn:
    url: str
    record: Path

    def requests(self) -> list[dict]:
        return [json.loads(line) for line in self.record.read_text().splitlines()]

    def usage_sums(self) -> TokenUsage:
        """What the stand-in told the CLI it spent, summed as the CLI's stats sum it."""
        prompt = completion = 0
        for r in self.requests():
            chunks = r["chunks"] or [r["response"]]
            (usage,) = [c["usageMetadata"] for c in chunks if "usageMetadata" in c]
            prompt += usage["promptTokenCount"]
            completion += usage["candidatesTokenCount"] + usage["thoughtsTokenCount"]
        return TokenUsage(prompt_tokens=prompt, completion_tokens=completion)

    def turns(self) -> list[list[str]]:
        """The parts of each main turn the stand-in answered: tool names, or the text it ended with."""
        turns = []
        for r in self.requests():
            if r["chunks"]:
                parts = r["chunks"][-1]["candidates"][0]["content"]["parts"]
                turns.append([p["functionCall"]["name"] if "functionCall" in p else p["text"] for p in parts])
        return turns


@pytest.fixture
def gemini_standin(stand_in):
    port, record = stand_in(GEMINI_SERVER)
    return GeminiStandIn(f"http://127.0.0.1:{port}", record)


@pytest.mark.mujoco
@pytest.mark.skipif(
    find_cli("gemini") is None,
    reason="Gemini CLI is not installed: run `make agent-clis` (or npm install -g @google/gemini-cli)",
)
def test_a_real_gemini_cli_commits_a_round_through_the_arbo_server_against_a_local_gemini_api(
    tmp_path: Path, gemini_standin: GeminiStandIn, monkeypatch
):
    # The CLI's user folder, not the developer's ~/.gemini: API-key auth (with GOOGLE_GEMINI_BASE_URL set
    # the CLI would pick its 'gateway' auth, which headless runs refuse), and no usage statistics sent.
    gemini_home = tmp_path / "gemini-home"
    (gemini_home / ".gemini").mkdir(parents=True)
    settings = {
        "security": {"auth": {"selectedType": "gemini-api-key"}},
        "privacy": {"usageStatisticsEnabled": False},
    }
    (gemini_home / ".gemini" / "settings.json").write_text(json.dumps(settings))
    monkeypatch.setenv("GEMINI_API_KEY", KEY)
    monkeypatch.setenv("GOOGLE_GEMINI_BASE_URL", gemini_standin.url)
    monkeypatch.setenv("GEMINI_CLI_HOME", str(gemini_home))
    done = arbo_run(
        *SEARCH[:-6], "--budget", "1", "--n-max", "1", "--max-attempts", "1", "--agent", "gemini",
        "--agent-env", "GEMINI_API_KEY", "--agent-env", "GOOGLE_GEMINI_BASE_URL", "--agent-env", "GEMINI_CLI_HOME",
        "--round-timeout", "150", "--runs-dir", str(tmp_path), "--run-id", "gemini",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    run = tmp_path / "gemini"
    log = (run / "host" / "logs" / "round_001.log").read_text()
    (line,) = observations(run)
    assert line["decision"] in ("accepted", "rejected"), log[-3000:]
    assert (line["samples_used"], line["branch"]) == (1, "explore/distance-probe")

    requests = gemini_standin.requests()
    assert [r["status"] for r in requests if r["status"] != 200] == [], requests[-1]["response"]
    assert {r["api_key"] for r in requests} == {KEY}
    assert all(r["path"].startswith("/v1beta/models/") for r in requests)
    assert gemini_standin.turns() == [
        [f"{PREFIX}get_round"],
        [f"{PREFIX}checkout"],
        [f"{PREFIX}write_candidate"],
        [f"{PREFIX}write_analysis", f"{PREFIX}commit_round"],
        ["The round is committed."],
    ]
    # The commit the CLI handed back to the model is the one the host scored.
    last = json.dumps(requests[-1]["request"]["contents"][-1])
    assert line["commit"] in last
    files = subprocess.run(
        ["git", "show", "--name-only", "--format=", line["commit"]],
        cwd=run / "workspace", capture_output=True, text=True, check=True,
    ).stdout.split()  # fmt: skip
    assert sorted(files) == ["analysis.md", "iteration_001/reward1.py"]
    assert (run / "workspace" / "iteration_001" / "reward1.py").read_text() == CANDIDATE

    # Tokens: what the CLI's `-o json` stats say, read back from the round log, are the stand-in's own.
    assert TokenUsage(**line["tokens"]) == gemini_standin.usage_sums()
    first = log.splitlines()[0]
    assert "GEMINI_CLI_TRUST_WORKSPACE=true" in first
    assert "--allowed-mcp-server-names arbo" in first
    assert_records_agree(run)


def test_gemini_s_indented_json_output_after_its_warnings_gives_the_tokens_of_every_model():
    # The shape Gemini CLI 0.61.0 prints with `-o json`, stderr warnings first, as a round log holds it.
    stats = {
        "models": {
            "gemini-3.5-flash-lite": {"tokens": {"input": 5, "prompt": 5, "candidates": 2, "thoughts": 0}},
            "gemini-3.8-flash": {"tokens": {"input": 11, "prompt": 11, "candidates": 3, "thoughts": 4}},
        },
        "tools": {"totalCalls": 5},
    }
    output = json.dumps({"session_id": "s", "response": "done", "stats": stats}, indent=2)
    log = (
        "$ cd /run/host/agents/round_001 && gemini -p ...\n"
        "Ripgrep is not available. Falling back to GrepTool.\n"
        '[Routing] failed: _ZodError: [\n  {\n    "code": "invalid_type"\n  }\n]\n'
        f"{output}\n[arbo] agent exit status 0, 14.4 s\n"
    )
    assert parse_usage("gemini", log) == TokenUsage(prompt_tokens=16, completion_tokens=9)
    assert parse_usage("gemini", log.replace(output, output[: len(output) // 2])) is None
