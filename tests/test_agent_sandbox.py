"""The agent sandbox: what an agent run can see and write, on the real bwrap, and who may run without it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from arbo_mcp.host.agents import AgentView, sandbox
from arbo_mcp.host.agents.kinds import refusal_without_sandbox, shell_capable
from arbo_mcp.host.agents.launch import Launch, run_agent
from arbo_mcp.host.runconfig import RunConfig
from tests.conftest import ROOT, processes_with
from tests.test_host_loop import arbo_run

needs_bwrap = pytest.mark.skipif(
    sandbox.probe().isolation != "bwrap", reason=f"no bwrap sandbox here: {sandbox.probe().reason}"
)

# What the agent tries, from inside; each line of its output is one probe's result.
PROBE = r"""
import json, os, sys
def can(action):
    try:
        action()
        return "yes"
    except OSError as error:
        return type(error).__name__
def write(path):
    with open(path, "w") as f:
        f.write("x")
run, home, code, other, temp, host_pid = sys.argv[1:7]
print(json.dumps({
    "host_exists": os.path.exists(os.path.join(run, "host")),
    "run_listing": sorted(os.listdir(run)),
    "write_workspace": can(lambda: write(os.path.join(run, "workspace", "mine.txt"))),
    "write_run_root": can(lambda: write(os.path.join(run, "planted.txt"))),
    "write_home": can(lambda: write(os.path.join(home, "session.json"))),
    "write_code_under_home": can(lambda: write(os.path.join(code, "evil.py"))),
    "other_run_exists": os.path.exists(other),
    "host_temp_file_exists": os.path.exists(temp),
    "write_etc": can(lambda: write("/etc/arbo-planted")),
    "host_process_visible": os.path.exists(f"/proc/{host_pid}"),
    "uid": os.getuid(),
}))
"""


@pytest.fixture
def layout(tmp_path: Path) -> dict[str, Path]:
    runs = tmp_path / "runs"
    for folder in ("runs/r1/workspace", "runs/r1/host/cache", "runs/r2/host", "home/project/code"):
        (tmp_path / folder).mkdir(parents=True)
    (runs / "r1" / "host" / "key").write_text("secret\n")
    (runs / "r1" / "recording.rrd").write_bytes(b"rrd")
    return {
        "run": runs / "r1",
        "other": runs / "r2" / "host",
        "home": tmp_path / "home",
        "code": tmp_path / "home" / "project" / "code",
    }


def probe_from_inside(layout: dict[str, Path], tmp_path: Path) -> dict:
    temp = Path("/tmp") / f"arbo-host-temp-{os.getpid()}"
    temp.write_text("the oracle's checkpoints live in temp folders")
    try:
        view = AgentView(
            run_root=layout["run"],
            workspace=layout["run"] / "workspace",
            home=layout["home"],
            protected=(*sandbox.host_code_paths(), layout["code"]),
        )
        argv = [sys.executable, "-c", PROBE, str(layout["run"]), str(layout["home"]), str(layout["code"])]
        argv += [str(layout["other"]), str(temp), str(os.getpid())]
        done = subprocess.run(
            sandbox.wrap(argv, view, layout["run"] / "workspace"), capture_output=True, text=True, timeout=60
        )
    finally:
        temp.unlink()
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@needs_bwrap
def test_inside_the_sandbox_the_run_shows_its_workspace_alone_and_only_it_and_home_are_writable(
    layout: dict[str, Path], tmp_path: Path
):
    seen = probe_from_inside(layout, tmp_path)
    assert seen["host_exists"] is False
    assert seen["run_listing"] == ["workspace"]  # no host/, no recording.rrd, no run.toml
    assert seen["write_workspace"] == "yes"
    assert seen["write_run_root"] != "yes"
    assert seen["write_home"] == "yes"
    assert seen["write_code_under_home"] == "OSError"  # read-only file system
    assert seen["write_etc"] == "OSError"
    assert seen["other_run_exists"] is False
    assert seen["host_temp_file_exists"] is False
    assert seen["host_process_visible"] is False
    assert (layout["run"] / "workspace" / "mine.txt").exists()
    assert (layout["home"] / "session.json").exists()
    assert not (layout["code"] / "evil.py").exists()


@needs_bwrap
def test_nothing_inside_can_unmount_the_mask_over_the_run(layout: dict[str, Path]):
    view = AgentView(run_root=layout["run"], workspace=layout["run"] / "workspace", home=layout["home"])
    script = f"umount {layout['run']} ; cat {layout['run']}/host/key"
    done = subprocess.run(
        sandbox.wrap(["/bin/sh", "-c", script], view, layout["run"] / "workspace"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert "secret" not in done.stdout
    assert done.returncode != 0


@needs_bwrap
def test_everything_an_agent_starts_dies_with_its_run_even_outside_its_session(
    layout: dict[str, Path], tmp_path: Path
):
    view = AgentView(run_root=layout["run"], workspace=layout["run"] / "workspace", home=layout["home"])
    launch = Launch(argv=["/bin/sh", "-c", "setsid sleep 3301 & sleep 3302 & exit 0"], cwd=layout["run"])
    prompt = tmp_path / "prompt.md"
    prompt.write_text("")
    outcome = run_agent(
        launch, prompt_file=prompt, log_file=tmp_path / "log", timeout=60, env=dict(os.environ), view=view
    )
    assert outcome.returncode == 0
    # The kernel kills what is left in the PID namespace once its first process ends; give it a moment.
    deadline = time.monotonic() + 10
    while processes_with("sleep 3301") or processes_with("sleep 3302"):
        assert time.monotonic() < deadline, "processes started in the sandbox outlived it"
        time.sleep(0.05)
    assert "[arbo] in the bwrap sandbox" in (tmp_path / "log").read_text()


def test_a_run_directory_that_holds_the_agents_home_is_refused(tmp_path: Path):
    run = tmp_path / "run"
    (run / "workspace").mkdir(parents=True)
    view = AgentView(run_root=run, workspace=run / "workspace", home=run / "home")
    (run / "home").mkdir()
    if sandbox.probe().isolation != "bwrap":
        pytest.skip("bwrap is not installed")
    with pytest.raises(
        sandbox.SandboxError, match="holds the agent's HOME: keep run directories in a folder of their own"
    ):
        sandbox.wrap(["true"], view, run)


@pytest.mark.parametrize(
    ("agent", "shell"),
    [
        ("claude", True),
        ("codex", True),
        ("gemini", True),
        ("command:python my_agent.py", True),
        ("scripted", False),
        ("openai", False),
        ("baseline:eureka", False),
        ("none", False),
    ],
)
def test_agents_that_can_run_commands_of_their_own_are_named_shell_capable(agent: str, shell: bool):
    assert shell_capable(agent) is shell


def config(**fields) -> RunConfig:
    return RunConfig(run_id="r", task="reacher", budget=1, max_attempts=1, n_max=1, **fields)


def test_a_shell_capable_agent_without_a_sandbox_is_refused_unless_the_user_accepts_the_risk():
    refusal = refusal_without_sandbox(config(agent="command:true", isolation="none"))
    assert refusal is not None
    assert "--unsafe-agent" in refusal
    assert "bubblewrap" in refusal
    assert refusal_without_sandbox(config(agent="command:true", isolation="none", unsafe_agent=True)) is None
    assert refusal_without_sandbox(config(agent="scripted", isolation="none")) is None
    assert refusal_without_sandbox(config(agent="command:true", isolation="bwrap")) is None


def test_arbo_run_refuses_a_command_agent_without_a_sandbox_and_says_what_to_do(tmp_path: Path):
    done = arbo_run(
        "--task", "reacher", "--profile", "quick", "--budget", "1", "--max-attempts", "1", "--agent",
        "command:true", "--agent-sandbox", "none", "--runs-dir", str(tmp_path), "--run-id", "x",
    )  # fmt: skip
    assert done.returncode == 2
    assert "--unsafe-agent" in done.stderr
    assert not (tmp_path / "x").exists()


def test_arbo_run_says_how_agents_are_isolated_and_records_it(tmp_path: Path):
    common = ["--task", "reacher", "--profile", "quick", "--budget", "1", "--max-attempts", "1"]
    unsafe = arbo_run(
        *common, "--agent", "command:true", "--agent-sandbox", "none", "--unsafe-agent",
        "--runs-dir", str(tmp_path), "--run-id", "unsafe",
    )  # fmt: skip
    assert unsafe.returncode == 0, unsafe.stderr
    assert "agent sandbox: none" in unsafe.stderr
    toml = (tmp_path / "unsafe" / "run.toml").read_text()
    assert 'isolation = "none"' in toml
    assert "unsafe_agent = true" in toml
    if sandbox.probe().isolation == "bwrap":
        safe = arbo_run(*common, "--agent", "command:true", "--runs-dir", str(tmp_path), "--run-id", "safe")
        assert safe.returncode == 0, safe.stderr
        assert "agent sandbox: bwrap" in safe.stderr
        assert 'isolation = "bwrap"' in (tmp_path / "safe" / "run.toml").read_text()


@needs_bwrap
def test_arbo_serve_runs_the_server_where_the_runs_host_folder_does_not_exist(tmp_path: Path):
    from tests.server_fixtures import build_run

    run = build_run(tmp_path / "run")
    (run.root / "host").mkdir(exist_ok=True)
    (run.root / "host" / "key").write_text("secret\n")
    server = subprocess.Popen(
        [sys.executable, "-m", "arbo_mcp.cli", "serve", "--run", str(run.root)],
        cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        # The server's own command line: `python -m arbo_mcp.server.cli [variant flags] --run ROOT`.
        deadline = time.monotonic() + 60
        while not (
            inner := [
                p
                for p in processes_with(f"--run {run.root}")
                if "python" in Path(_argv0(p)).name and "arbo_mcp.server.cli" in _cmdline(p)
            ]
        ):
            assert server.poll() is None, server.stderr.read().decode()
            assert time.monotonic() < deadline, "the sandboxed server did not start within 60 s"
            time.sleep(0.1)
        view = Path(f"/proc/{inner[0]}/root")
        assert (view / str(run.root).lstrip("/") / "workspace" / "env.py").exists()
        assert not (view / str(run.root).lstrip("/") / "host").exists()
    finally:
        server.kill()
        server.wait(timeout=10)
        for stream in (server.stdin, server.stdout, server.stderr):
            stream.close()


def _argv0(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode()
    except OSError:
        return ""


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def test_the_stdio_entries_of_mcp_config_start_the_server_through_the_sandboxing_arbo_serve(tmp_path: Path):
    from tests.server_fixtures import build_run

    run = build_run(tmp_path / "run")
    done = subprocess.run(
        [sys.executable, "-m", "arbo_mcp.cli", "mcp-config", "--client", "claude", "--run", str(run.root)],
        cwd=ROOT, capture_output=True, text=True, timeout=60, check=True,
    )  # fmt: skip
    entry = json.loads(done.stdout)["mcpServers"]["arbo"]
    assert entry["args"] == ["-m", "arbo_mcp.cli", "serve", "--run", str(run.root)]


@needs_bwrap
def test_paths_named_by_agent_env_variables_are_the_agents_own_but_never_a_folder_that_holds_the_run(
    layout: dict[str, Path], tmp_path: Path
):
    config_home = tmp_path / "gemini-home"  # under /tmp, which the sandbox otherwise hides
    config_home.mkdir()
    view = AgentView(
        run_root=layout["run"],
        workspace=layout["run"] / "workspace",
        home=layout["home"],
        own=(config_home, Path("/"), layout["run"].parent),
    )
    script = f"echo ok > {config_home}/settings.json; ls {layout['run']}; touch /etc/arbo-planted"
    done = subprocess.run(
        sandbox.wrap(["/bin/sh", "-c", script], view, layout["run"] / "workspace"),
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert (config_home / "settings.json").read_text() == "ok\n"
    assert done.stdout.split() == ["workspace"]
    assert "Read-only file system" in done.stderr
    assert not Path("/etc/arbo-planted").exists()
