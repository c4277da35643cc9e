"""Per-round launches of the CLI coding agents: their flags and the per-run config files they read.

One agent run per round is the method's proposal operator. Each CLI gets the arbo server for that run
only (never the user's other servers), a permission setting that needs no human, and the rendered
round prompt; its JSON output is kept so the host can read back the tokens it spent. The flags were
checked against the versions named in `VERIFIED` (docs/agents.md).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

from arbo_mcp.host.agents.launch import Launch
from arbo_mcp.host.agents.mcp_config import SERVER_NAME, ServerSpec, mcp_config
from arbo_mcp.host.agents.names import CLAUDE, CLI_AGENTS, CODEX, GEMINI

VERIFIED = {CLAUDE: "Claude Code 2.1.346", CODEX: "codex-cli 0.171.0", GEMINI: "Gemini CLI 0.61.0"}


NPM_PACKAGES = {CLAUDE: "@anthropic-ai/claude-code", CODEX: "@openai/codex", GEMINI: "@google/gemini-cli"}
_PROJECT_TOOLS = Path(__file__).resolve().parents[3] / ".tools" / "node_modules" / ".bin"


def find_cli(agent: str) -> str | None:
    """The agent CLI's executable: on PATH, else where `make agent-clis` puts it."""
    found = shutil.which(agent)
    if found is None and (_PROJECT_TOOLS / agent).exists():
        found = str(_PROJECT_TOOLS / agent)
    return found


def missing_cli_message(agent: str) -> str:
    return (
        f"{agent} is not installed: run `make agent-clis` (into .tools/) or "
        f"`npm install -g {NPM_PACKAGES[agent]}`, then log it in or name its API key with --agent-env"
    )


@dataclass(frozen=True)
class CliRun:
    """What one CLI agent run for a round is given."""

    prompt: str
    workspace: Path
    scratch: Path
    """The run's own folder, for its config files."""
    server: ServerSpec
    extra: tuple[str, ...] = ()
    """The user's arguments (`--model`, `--agent-arg`), placed where the CLI takes them."""


def prepare(agent: str, run: CliRun) -> Launch:
    """The launch of one `agent` run for a round, writing its per-run config files into `run.scratch`."""
    if agent not in PREPARE:
        raise ValueError(f"{agent!r} is not a CLI agent: choose one of {', '.join(CLI_AGENTS)}")
    run.scratch.mkdir(parents=True, exist_ok=True)
    return PREPARE[agent](find_cli(agent) or agent, run)


def _claude(binary: str, run: CliRun) -> Launch:
    config = run.scratch / "mcp.json"
    config.write_text(mcp_config("claude", run.server))
    argv = [binary, "-p", run.prompt, "--mcp-config", str(config), "--strict-mcp-config"]
    argv += ["--output-format", "json", "--allowedTools", f"mcp__{SERVER_NAME}", "--tools", ""]
    argv += ["--permission-mode", "dontAsk", "--no-session-persistence", *run.extra]
    return Launch(argv=argv, cwd=run.workspace, scratch=(run.scratch,))


def _codex(binary: str, run: CliRun) -> Launch:
    home = run.scratch / "codex"
    home.mkdir(exist_ok=True)
    # `codex exec` samples the model without waiting for an MCP server unless it is required: the
    # first request would then go out without the arbo tools, which a round cannot do without.
    # Required, Codex waits for the server (up to startup_timeout_sec) and exits if it cannot start.
    (home / "config.toml").write_text(mcp_config("codex", run.server) + "required = true\n")
    argv = [binary, "exec", "--json", "--ephemeral", "--cd", str(run.workspace)]
    # The prompt is read from stdin ('-'), which must stay the last argument.
    argv += ["--sandbox", "workspace-write", "-c", 'approval_policy="never"', *run.extra, "-"]
    env = {"CODEX_HOME": str(home)}
    return Launch(argv=argv, cwd=run.workspace, env=env, prompt_on_stdin=True, scratch=(run.scratch,))


def _gemini(binary: str, run: CliRun) -> Launch:
    # Gemini reads a project's servers from <cwd>/.gemini/settings.json: the scratch folder is that
    # project, and the workspace is added as a directory its file tools may read.
    settings = run.scratch / ".gemini" / "settings.json"
    settings.parent.mkdir(exist_ok=True)
    settings.write_text(mcp_config("gemini", run.server))
    argv = [binary, "-p", run.prompt, "-o", "json", "--allowed-mcp-server-names", SERVER_NAME]
    argv += ["--include-directories", str(run.workspace), *run.extra]
    # An untrusted folder's servers are disabled; the host made this folder, so it vouches for it
    # (in a trust file of its own, so the user's list of trusted folders is neither read nor changed).
    trusted = run.scratch / "trustedFolders.json"
    trusted.write_text(json.dumps({str(run.scratch): "TRUST_FOLDER"}) + "\n")
    env = {"GEMINI_CLI_TRUST_WORKSPACE": "true", "GEMINI_CLI_TRUSTED_FOLDERS_PATH": str(trusted)}
    return Launch(argv=argv, cwd=run.scratch, env=env, scratch=(run.scratch,))


PREPARE = {CLAUDE: _claude, CODEX: _codex, GEMINI: _gemini}
"""Each CLI's launch, given its executable."""
