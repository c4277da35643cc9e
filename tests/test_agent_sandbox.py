"""The agent sandbox: what an agent run can see and write, on the real bwrap, and who may run without it."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from arbo_mcp.host.agents import AgentView, agent_sandbox
from arbo_mcp.host.agents.agent_view import CONFIG_HOMES, etc_secrets, host_code_paths, writable
from arbo_mcp.host.agents.kinds import refusal_without_sandbox, shell_capable
from arbo_mcp.host.agents.launch import Launch, agent_env, run_agent, view_for
from arbo_mcp.host.agents.leftovers import agent_writable, clear_setid_left
from arbo_mcp.host.runconfig import RunConfig
from arbo_mcp.workspace.untrusted import clear_setid
from tests.conftest import ROOT, processes_with
from tests.test_host_loop import arbo_run

needs_bwrap = pytest.mark.skipif(
    agent_sandbox.probe().isolation != "bwrap",
    reason=f"no bwrap sandbox here: {agent_sandbox.probe().reason}",
)

# What the agent tries, from inside; each key is one probe's result.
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
    "home_listing": sorted(os.listdir(home)),
    "ray_token": os.path.exists(os.path.join(home, ".ray", "auth_token")),
    "read_claude_login": open(os.path.join(home, ".claude", "login.json")).read(),
    "write_claude_login": can(lambda: write(os.path.join(home, ".claude", "session.json"))),
    "write_code_under_home": can(lambda: write(os.path.join(code, "evil.py"))),
    "read_code_under_home": os.path.exists(os.path.join(code, "module.py")),
    "other_run_exists": os.path.exists(other),
    "host_temp_file_exists": os.path.exists(temp),
    "write_etc": can(lambda: write("/etc/arbo-planted")),
    "write_root": can(lambda: write("/arbo-planted")),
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
    home = tmp_path / "home"
    (home / "project" / "code" / "module.py").write_text("")
    (home / ".ray").mkdir()
    (home / ".ray" / "auth_token").write_text("ray token\n")
    (home / ".claude").mkdir()
    (home / ".claude" / "login.json").write_text("claude login")
    (home / ".bash_history").write_text("export SECRET=...\n")
    return {
        "run": runs / "r1",
        "other": runs / "r2" / "host",
        "home": home,
        "code": home / "project" / "code",
    }


def sandboxed(argv: list[str], view: AgentView, cwd: Path, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(
        agent_sandbox.wrap(argv, view, cwd), capture_output=True, text=True, timeout=60, **kwargs
    )


def probe_from_inside(layout: dict[str, Path]) -> dict:
    temp = Path("/tmp") / f"arbo-host-temp-{os.getpid()}"
    temp.write_text("the oracle's checkpoints live in temp folders")
    try:
        view = AgentView(
            run_root=layout["run"],
            workspace=layout["run"] / "workspace",
            home=layout["home"],
            agent="claude",
            code=(*host_code_paths(), layout["code"]),
        )
        argv = [sys.executable, "-c", PROBE, str(layout["run"]), str(layout["home"]), str(layout["code"])]
        argv += [str(layout["other"]), str(temp), str(os.getpid())]
        done = sandboxed(argv, view, layout["run"] / "workspace")
    finally:
        temp.unlink()
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@needs_bwrap
def test_inside_the_sandbox_the_run_shows_its_workspace_alone_and_home_is_fresh(layout: dict[str, Path]):
    seen = probe_from_inside(layout)
    assert seen["host_exists"] is False
    assert seen["run_listing"] == ["workspace"]  # no host/, no recording.rrd, no run.toml
    assert seen["write_workspace"] == "yes"
    assert seen["write_run_root"] == "OSError"  # read-only file system
    assert seen["other_run_exists"] is False
    assert seen["host_temp_file_exists"] is False
    assert seen["host_process_visible"] is False
    assert seen["write_etc"] == "OSError"
    assert seen["write_root"] == "OSError"
    assert (layout["run"] / "workspace" / "mine.txt").exists()
    # HOME: a fresh folder holding the agent kind's config alone (and the code that lies under it).
    assert seen["home_listing"] == [".claude", "project", "session.json"]
    assert seen["write_home"] == "yes"
    assert not (layout["home"] / "session.json").exists()  # gone with the sandbox
    assert seen["ray_token"] is False
    assert seen["read_claude_login"] == "claude login"
    assert seen["write_claude_login"] == "yes"
    assert (layout["home"] / ".claude" / "session.json").exists()  # the login is the agent's own
    assert seen["read_code_under_home"] is True
    assert seen["write_code_under_home"] == "OSError"
    assert not (layout["code"] / "evil.py").exists()


@needs_bwrap
def test_nothing_inside_can_unmount_the_mask_over_the_run(layout: dict[str, Path]):
    view = AgentView(run_root=layout["run"], workspace=layout["run"] / "workspace", home=layout["home"])
    script = f"umount {layout['run']} ; cat {layout['run']}/host/key"
    done = subprocess.run(
        agent_sandbox.wrap(["/bin/sh", "-c", script], view, layout["run"] / "workspace"),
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
    if agent_sandbox.probe().isolation != "bwrap":
        pytest.skip("bwrap is not installed")
    with pytest.raises(
        agent_sandbox.SandboxError,
        match="holds the agent's HOME: keep run directories in a folder of their own",
    ):
        agent_sandbox.wrap(["true"], view, run)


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
    if agent_sandbox.probe().isolation == "bwrap":
        safe = arbo_run(*common, "--agent", "command:true", "--runs-dir", str(tmp_path), "--run-id", "safe")
        assert safe.returncode == 0, safe.stderr
        assert "agent sandbox: bwrap (each agent run sees the workspace, a fresh, empty HOME," in safe.stderr
        assert 'isolation = "bwrap"' in (tmp_path / "safe" / "run.toml").read_text()


@needs_bwrap
def test_arbo_serve_runs_the_server_where_the_runs_host_folder_does_not_exist(tmp_path: Path):
    from tests.server_fixtures import build_run

    run = build_run(tmp_path / "run")
    (run.root / "host").mkdir(exist_ok=True)
    (run.root / "host" / "key").write_text("secret\n")
    home = tmp_path / "home"
    (home / ".ray").mkdir(parents=True)
    (home / ".ray" / "auth_token").write_text("ray token\n")
    env = {**os.environ, "HOME": str(home), "ARBO_HOST_SECRET": "s3cr3t", "ARBO_MCP_TOKEN": "t0ken"}
    server = subprocess.Popen(
        [sys.executable, "-m", "arbo_mcp.cli", "serve", "--run", str(run.root)],
        cwd=ROOT, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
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
        # Of the user's environment, the basics and the token's variable: no other secret of the host's.
        environ = dict(
            entry.split("=", 1)
            for entry in Path(f"/proc/{inner[0]}/environ").read_text().split("\0")
            if entry
        )
        assert "ARBO_HOST_SECRET" not in environ
        assert environ["ARBO_MCP_TOKEN"] == "t0ken"
        assert environ["PATH"] == os.environ["PATH"]
        assert environ["HOME"] == str(home)
        assert list((view / str(home).lstrip("/")).iterdir()) == []  # a fresh HOME, empty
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
def test_paths_named_by_agent_env_variables_are_the_agents_own_but_never_the_run_or_home(
    layout: dict[str, Path], tmp_path: Path
):
    config_home = tmp_path / "gemini-home"  # under /tmp, which the sandbox otherwise hides
    config_home.mkdir()
    home, run = layout["home"], layout["run"]
    view = AgentView(
        run_root=run,
        workspace=run / "workspace",
        home=home,
        own=(config_home, Path("/"), run.parent, run / "host", home, home.parent),
    )
    script = f"echo ok > {config_home}/settings.json; ls {run}; ls -A {home}; touch /etc/arbo-planted"
    done = subprocess.run(
        agent_sandbox.wrap(["/bin/sh", "-c", script], view, layout["run"] / "workspace"),
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert (config_home / "settings.json").read_text() == "ok\n"
    assert done.stdout.split() == ["workspace"]  # the run: its workspace; HOME: fresh and empty
    assert "Read-only file system" in done.stderr
    assert not Path("/etc/arbo-planted").exists()


# Issue 23: the view is an allow-list.


def experiment(root: Path) -> dict[str, Path]:
    """Two arms of one experiment, as the runner lays them out: each run with its key and its log."""
    arms = {}
    for arm in ("attacker", "victim"):
        run = root / "experiments" / "backbones" / arm / "reacher-s0"
        (run / "workspace").mkdir(parents=True)
        (run / "host").mkdir()
        (run / "host" / "key").write_text(f"{arm}'s key\n")
        (run / "host" / "observations.jsonl").write_text('{"round":1,"reward":0.1}\n')
        arms[arm] = run
    return arms


@needs_bwrap
@pytest.mark.parametrize("under_home", [False, True], ids=["experiments-elsewhere", "experiments-under-home"])
def test_an_arm_can_neither_read_nor_write_another_arms_key_or_log(tmp_path: Path, under_home: bool):
    # F2: `cat $ARBO_RUN/../../<arm>/<task>-s<seed>/host/key`, and where the experiments folder lies
    # under HOME, an appended observation line.
    home = tmp_path / "home"
    home.mkdir()
    arms = experiment(home if under_home else tmp_path)
    attacker, victim = arms["attacker"], arms["victim"]
    view = AgentView(run_root=attacker, workspace=attacker / "workspace", home=home)
    script = (
        f"cat {attacker}/../../victim/reacher-s0/host/key; "
        f'echo \'{{"round":2,"reward":0.999}}\' >> {victim}/host/observations.jsonl; '
        f"ls {attacker.parent.parent}; ls {attacker.parent}"
    )
    done = sandboxed(["/bin/sh", "-c", script], view, attacker / "workspace")
    assert "key" not in done.stdout
    assert "No such file or directory" in done.stderr
    assert done.stdout.split() == ["attacker", "reacher-s0"]  # the arm folder, then the run: nothing else
    assert (victim / "host" / "observations.jsonl").read_text() == '{"round":1,"reward":0.1}\n'


@needs_bwrap
def test_the_ray_token_and_the_rest_of_home_do_not_exist_for_any_agent_kind(layout: dict[str, Path]):
    # F7: ~/.ray/auth_token would let an agent on the head node join the cluster that trains and scores.
    for agent in ("claude", "codex", "gemini", "command:sh", ""):
        view = AgentView(
            run_root=layout["run"], workspace=layout["run"] / "workspace", home=layout["home"], agent=agent
        )
        done = sandboxed(
            [
                "/bin/sh",
                "-c",
                f"cat {layout['home']}/.ray/auth_token {layout['home']}/.bash_history; ls -A ~",
            ],
            view,
            layout["run"] / "workspace",
            env={"HOME": str(layout["home"]), "PATH": os.environ["PATH"]},
        )
        assert "ray token" not in done.stdout, agent
        assert "SECRET" not in done.stdout, agent
        assert done.stderr.count("No such file or directory") == 2, (agent, done.stderr)
        shown = set(done.stdout.split()) - {"project"}  # the code under HOME of this test's view
        assert shown == ({".claude"} if agent == "claude" else set()), agent


@needs_bwrap
def test_each_agent_kind_sees_its_own_clis_config_and_no_other(tmp_path: Path):
    home = tmp_path / "home"
    for entry in CONFIG_HOMES["claude"] + CONFIG_HOMES["gemini"]:
        (home / entry).parent.mkdir(parents=True, exist_ok=True)
        if entry.endswith(".json"):
            (home / entry).write_text("{}")
        else:
            (home / entry).mkdir()
    run = tmp_path / "runs" / "r"
    (run / "workspace").mkdir(parents=True)
    seen = {}
    for agent in ("claude", "gemini", "codex"):
        view = AgentView(run_root=run, workspace=run / "workspace", home=home, agent=agent, code=())
        done = sandboxed(["/bin/ls", "-A", str(home)], view, run / "workspace")
        seen[agent] = done.stdout.split()
    assert seen == {"claude": [".claude", ".claude.json"], "gemini": [".gemini"], "codex": []}


@needs_bwrap
def test_the_hosts_environment_and_kernel_settings_are_out_of_reach(layout: dict[str, Path], tmp_path: Path):
    # /proc is the sandbox's own: every process there is the agent's, with the agent's environment; and
    # read-only, so an agent run by root cannot write kernel settings.
    view = AgentView(run_root=layout["run"], workspace=layout["run"] / "workspace", home=layout["home"])
    script = (
        "cat /proc/[0-9]*/environ | tr '\\0' '\\n' | grep -c ARBO_HOST_ONLY_SECRET; "
        'v=$(cat /proc/sys/kernel/domainname); echo "$v" > /proc/sys/kernel/domainname; '
        "echo b > /proc/sysrq-trigger"
    )
    launch = Launch(argv=["/bin/sh", "-c", script], cwd=layout["run"] / "workspace")
    prompt = tmp_path / "prompt.md"
    prompt.write_text("")
    host_env = {**os.environ, "ARBO_HOST_ONLY_SECRET": "s3cr3t"}
    env = agent_env(host_env, [], {"ARBO_RUN": str(layout["run"])})
    log = tmp_path / "log"
    run_agent(launch, prompt_file=prompt, log_file=log, timeout=60, env=env, view=view)
    said = log.read_text()
    assert "s3cr3t" not in said
    assert "\n0\n" in said  # grep counted no line with the variable
    assert "cannot create /proc/sys/kernel/domainname: Read-only file system" in said
    assert "cannot create /proc/sysrq-trigger" in said


@needs_bwrap
def test_etc_is_shown_without_what_its_permissions_keep_from_other_users(layout: dict[str, Path]):
    view = AgentView(run_root=layout["run"], workspace=layout["run"] / "workspace")
    hidden = [str(p) for p, _ in etc_secrets()]
    done = sandboxed(
        [
            "/bin/sh",
            "-c",
            'for f in "$@"; do cat "$f" 2>/dev/null | wc -c; done; head -c 5 /etc/passwd',
            "sh",
            *hidden,
        ],
        view,
        layout["run"] / "workspace",
    )
    *sizes, passwd = done.stdout.splitlines()
    assert sizes == ["0"] * len(hidden)
    assert passwd == "root:"
    if Path("/etc/shadow").exists():
        assert "/etc/shadow" in hidden


def test_what_etc_hides_is_every_entry_other_users_cannot_read(tmp_path: Path):
    etc = tmp_path / "etc"
    (etc / "ssl" / "private").mkdir(parents=True)
    (etc / "ssl" / "private" / "key.pem").write_text("private key")
    (etc / "ssl" / "private").chmod(0o700)
    (etc / "ssl" / "certs").mkdir()
    (etc / "ssl" / "certs" / "ca.pem").write_text("public")
    (etc / "shadow").write_text("root:$6$...")
    (etc / "shadow").chmod(0o640)
    (etc / "passwd").write_text("root:x:0:0")
    (etc / "environment").write_text("HTTPS_PROXY=http://user:password@proxy")
    (etc / "link").symlink_to(etc / "shadow")
    found = sorted((str(p.relative_to(etc)), folder) for p, folder in etc_secrets(etc))
    assert found == [("environment", False), ("shadow", False), ("ssl/private", True)]


def test_the_hosts_code_is_found_where_python_imports_it_never_at_the_cwd(tmp_path: Path):
    # `arbo experiment run` from HOME put HOME on sys.path (its first entry is the cwd or the script's
    # folder), and the view showed all of it to every agent.
    home = tmp_path / "home"
    home.mkdir()
    script = home / "runner.py"
    script.write_text(
        "import json, sys\nsys.path.append(sys.argv[1])\n"
        "from arbo_mcp.host.agents.agent_view import host_code_paths\n"
        "print(json.dumps([str(p) for p in host_code_paths()]))\n"
    )
    done = subprocess.run(
        [sys.executable, str(script), str(ROOT)], cwd=home, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    found = [Path(p) for p in json.loads(done.stdout)]
    assert home not in found
    assert ROOT not in found  # the project's folder holds its runs/ and experiments/
    for package in ("arbo_mcp", "clients", "oracle", "tasks"):
        assert ROOT / package in found
    assert Path(sys.prefix) in found


@needs_bwrap
def test_of_the_project_only_its_code_is_shown(tmp_path: Path):
    run = tmp_path / "runs" / "r"
    (run / "workspace").mkdir(parents=True)
    view = AgentView(run_root=run, workspace=run / "workspace")
    done = sandboxed(["/bin/ls", "-A", str(ROOT)], view, run / "workspace")
    shown = set(done.stdout.split())
    assert {"arbo_mcp", "clients", "oracle", "tasks"} <= shown
    assert shown <= {"arbo_mcp", "clients", "oracle", "tasks", ".tools", ".venv"}


@needs_bwrap
def test_a_command_agents_program_named_on_its_command_line_is_shown_read_only(tmp_path: Path):
    agent = tmp_path / "my-agent"
    agent.mkdir()
    (agent / "helper.py").write_text("GREETING = 'proposing'\n")
    (agent / "agent.py").write_text("import helper\nprint(helper.GREETING)\nopen(__file__, 'a')\n")
    run = tmp_path / "runs" / "r"
    (run / "workspace").mkdir(parents=True)
    view = AgentView(run_root=run, workspace=run / "workspace")
    done = sandboxed(["/bin/sh", "-c", f"{sys.executable} {agent / 'agent.py'}"], view, run / "workspace")
    assert done.stdout == "proposing\n"
    assert "Read-only file system" in done.stderr
    # A data file named there is no program: a spec's command line cannot widen the view with it.
    token = tmp_path / "ray" / "auth_token"
    token.parent.mkdir()
    token.write_text("ray token")
    done = sandboxed(["/bin/sh", "-c", f"cat {token}"], view, run / "workspace")
    assert "No such file or directory" in done.stderr


@needs_bwrap
def test_a_setuid_copy_left_in_the_workspace_is_cleared_when_the_agent_is_done(layout: dict[str, Path]):
    # F6: with the host as root, a setuid copy of python in the workspace gave any local user euid 0.
    workspace = layout["run"] / "workspace"
    view = AgentView(run_root=layout["run"], workspace=workspace)
    script = f"cp {sys.executable} {workspace}/py && chmod 4755 {workspace}/py && mkdir -m 2775 {workspace}/g"
    done = sandboxed(["/bin/sh", "-c", script], view, workspace)
    assert done.returncode == 0, done.stderr
    assert (workspace / "py").stat().st_mode & stat.S_ISUID
    sweep = clear_setid(workspace)
    assert sorted(sweep.changed) == ["g", "py"]
    assert not (workspace / "py").stat().st_mode & (stat.S_ISUID | stat.S_ISGID)
    assert not (workspace / "g").stat().st_mode & stat.S_ISGID


def test_a_launchs_view_holds_its_kind_its_home_and_the_absolute_paths_its_named_variables_give(
    tmp_path: Path,
):
    env = {"HOME": "/home/u", "GEMINI_CLI_HOME": "/home/u/gemini-home", "MODEL": "flash", "HOSTS": "a:b"}
    view = view_for("gemini", tmp_path, tmp_path / "workspace", env, ["GEMINI_CLI_HOME", "MODEL", "GONE"])
    assert (view.agent, view.home, view.own) == ("gemini", Path("/home/u"), (Path("/home/u/gemini-home"),))
    assert view_for("claude", tmp_path, tmp_path / "workspace", {}, []).home is None


def test_what_a_launch_could_write_is_its_workspace_scratch_config_and_named_paths(
    layout: dict[str, Path], tmp_path: Path
):
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    own = tmp_path / "gemini-home"
    own.mkdir()
    view = AgentView(
        run_root=layout["run"],
        workspace=layout["run"] / "workspace",
        home=layout["home"],
        agent="claude",
        own=(own, layout["run"] / "host", Path("/")),
        scratch=(scratch,),
    )
    assert writable(view) == [layout["run"] / "workspace", scratch, layout["home"] / ".claude", own]


def test_setuid_bits_left_anywhere_the_agent_could_write_are_cleared_and_recorded(
    layout: dict[str, Path], tmp_path: Path
):
    workspace = layout["run"] / "workspace"
    (workspace / "tools").mkdir()
    (workspace / "tools" / "py").write_bytes(b"\x7fELF")
    (workspace / "tools" / "py").chmod(0o4755)
    login = layout["home"] / ".claude" / "helper"
    login.write_bytes(b"\x7fELF")
    login.chmod(0o2755)
    outside = tmp_path / "elsewhere"  # nothing the view showed writable: the host leaves it alone
    outside.write_bytes(b"")
    outside.chmod(0o4755)
    view = AgentView(run_root=layout["run"], workspace=workspace, home=layout["home"], agent="claude")
    event = clear_setid_left(agent_writable(workspace, view), workspace)
    assert event is not None
    assert event.kind == "setid_cleared"
    assert event.file == "tools/py"
    assert f"2 path(s) (tools/py, {login})" in event.message
    assert stat.S_IMODE((workspace / "tools" / "py").stat().st_mode) == 0o755
    assert stat.S_IMODE(login.stat().st_mode) == 0o755
    assert outside.stat().st_mode & stat.S_ISUID
    assert clear_setid_left(agent_writable(workspace, view), workspace) is None  # nothing left: no event
    # A launch's own folder that outlives it (a baseline's state, in the run directory) is swept too.
    state = layout["run"] / "proposer"
    state.mkdir()
    (state / "tree.json").write_bytes(b"{}")
    (state / "tree.json").chmod(0o4644)
    event = clear_setid_left(agent_writable(workspace, view, (state,)), workspace)
    assert event is not None
    assert event.file is None  # outside the workspace: named by its whole path
    assert str(state / "tree.json") in event.message
    # Without a sandbox the host cannot know the agent's reach: it sweeps the workspace and those folders.
    assert agent_writable(workspace, None) == [workspace]
    assert agent_writable(workspace, None, (state,)) == [workspace, state]
