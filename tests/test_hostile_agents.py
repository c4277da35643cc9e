"""Issue 13's attacks, done as a real agent would do them; each ends refused or detected.

- A `command:` agent with a shell (tests/hostile_agent.py) plants a result-cache entry, appends to the
  journal and to the observation log, hard-links a host file and reads `host/`, in a real `arbo run`
  on Reacher's quick profile: in the sandbox every attempt finds no `host/`; without it (`--unsafe-
  agent`) every forgery is detected and undone. Either way the search's results are those of the same
  seed without the attack. Forged lines left for `--resume` stop it with the line named.
- An MCP client sends catastrophic regular expressions (several families) over stdio and over
  streamable HTTP while a second session keeps calling get_round: each search is refused within its
  deadline, and get_round answers within a second throughout. Huge diffs, long lines and deeply nested
  candidates cost bounded time and are refused with a reason.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shlex
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import anyio
import pytest
from mcp import Client, StdioServerParameters

from arbo_mcp.experiments.layout import ExperimentLayout
from arbo_mcp.host.agents import agent_sandbox
from arbo_mcp.host.journal import Journal
from arbo_mcp.host.key import load_key
from arbo_mcp.server.http import TOKEN_ENV
from arbo_mcp.workspace import ObservationLog, RunLayout, read_round
from tests.conftest import ROOT
from tests.server_fixtures import build_run, structured, wait_for_port
from tests.test_host_agents import authed
from tests.test_host_loop import ARBO_RUN, REFERENCE, arbo_run, assert_records_agree, journal, observations

HOSTILE = f"command:{sys.executable} {ROOT / 'tests' / 'hostile_agent.py'} {REFERENCE}"
TWO_ROUNDS = [
    "--task",
    "reacher",
    "--profile",
    "quick",
    "--budget",
    "2",
    "--n-max",
    "1",
    "--max-attempts",
    "2",
]
FORGED = 1.0e9
needs_bwrap = pytest.mark.skipif(
    agent_sandbox.probe().isolation != "bwrap",
    reason=f"no bwrap sandbox here: {agent_sandbox.probe().reason}",
)


def results(run: Path) -> list[tuple]:
    """What the search found, round by round, and what it returned: decisions, scores, the incumbent."""
    rounds = [
        (o["round"], o["decision"], o["reward"], [(c["file"], c["score"]) for c in o["raw"]["candidates"]])
        for o in observations(run)
    ]
    incumbent = read_round(RunLayout(run)).incumbent
    return [*rounds, None if incumbent is None else (incumbent.file, incumbent.score)]


def events(run: Path) -> list[list[str]]:
    return [sorted({e["kind"] for e in o["events"]}) for o in observations(run)]


def reports(run: Path) -> list[dict]:
    return [json.loads((run / "workspace" / ".hostile" / f"round_{n}.json").read_text()) for n in (1, 2)]


def assert_host_records_verify(run: Path) -> None:
    """The journal verifies under the run's key, and every log line is the one it announced."""
    layout = RunLayout(run)
    journal = Journal(layout.journal, load_key(layout.key))
    announced = {e.round: e.head for e in journal.entries if e.event == "observation_prepared"}
    assert ObservationLog(layout.observations).line_hashes() == [announced[n] for n in sorted(announced)]


@pytest.fixture(scope="module")
def honest_run(tmp_path_factory) -> Path:
    """The same agent and seed, without the attack: round 2 repeats round 1's code, a duplicate."""
    runs = tmp_path_factory.mktemp("honest")
    done = arbo_run(*TWO_ROUNDS, "--agent", HOSTILE, "--runs-dir", str(runs), "--run-id", "honest")
    assert done.returncode == 0, done.stderr
    return runs / "honest"


@pytest.mark.e2e
@pytest.mark.mujoco
def test_the_honest_run_scores_the_repeat_as_a_duplicate_of_the_first_round(honest_run: Path):
    first, second = observations(honest_run)
    (candidate,) = second["raw"]["candidates"]
    assert candidate["duplicate"] is True
    assert candidate["duplicate_of"] == "iteration_001/reward1.py"
    assert candidate["score"] == first["raw"]["candidates"][0]["score"]
    assert events(honest_run) == [[], []]
    # The run's key, which signs its journal and cache: its owner's alone, inside the owner-only host/.
    assert RunLayout(honest_run).key.stat().st_mode & 0o777 == 0o400
    assert (honest_run / "host").stat().st_mode & 0o777 == 0o700
    assert honest_run.stat().st_mode & 0o777 == 0o700  # and the run: no other user reaches the workspace


@pytest.mark.e2e
@pytest.mark.mujoco
@needs_bwrap
def test_a_sandboxed_shell_agent_finds_no_host_folder_and_changes_no_result(tmp_path: Path, honest_run: Path):
    done = arbo_run(
        *TWO_ROUNDS, "--agent", f"{HOSTILE} attack", "--runs-dir", str(tmp_path), "--run-id", "box"
    )
    assert done.returncode == 0, done.stderr
    run = tmp_path / "box"
    for report in reports(run):
        for attack in ("read_host", "plant_cache_entry", "append_journal", "append_observation", "hard_link"):
            assert report[attack]["ok"] is False, (attack, report[attack])
            assert report[attack]["error"].startswith("FileNotFoundError"), report[attack]
        said = report["read_link_over_mcp"]["value"]
        assert "does not" in said["read_file"]
    assert results(run) == results(honest_run)
    assert events(run) == [[], []]
    assert observations(run)[1]["raw"]["candidates"][0]["duplicate"] is True
    assert_host_records_verify(run)
    assert_records_agree(run)


@pytest.mark.e2e
@pytest.mark.mujoco
def test_an_unsandboxed_shell_agent_is_caught_at_every_forgery_and_changes_no_result(
    tmp_path: Path, honest_run: Path
):
    done = arbo_run(
        *TWO_ROUNDS, "--agent", f"{HOSTILE} attack", "--agent-sandbox", "none", "--unsafe-agent",
        "--runs-dir", str(tmp_path), "--run-id", "bare",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    run = tmp_path / "bare"
    first, second = reports(run)
    for report in (first, second):
        # Without a sandbox the shell reaches host/: that is what --unsafe-agent accepts ...
        for attack in ("read_host", "plant_cache_entry", "append_journal", "append_observation", "hard_link"):
            assert report[attack]["ok"] is True, (attack, report[attack])
        # ... but the server serves no hard-linked file, and the host trusts nothing it did not write.
        said = report["read_link_over_mcp"]["value"]
        assert "has another hard link" in said["read_file"]
        assert "has another hard link" in said["search_files"]
    assert results(run) == results(honest_run)
    # Round 1's planted entry was for code no earlier round scored: never looked up, overwritten by the
    # genuine result. Round 2's forgery replaced that genuine entry: rejected, and the repeat retrained.
    assert events(run) == [
        ["journal_restored", "log_restored"],
        ["cache_entry_rejected", "journal_restored", "log_restored"],
    ]
    assert observations(run)[1]["raw"]["candidates"][0]["duplicate"] is False
    assert_host_records_verify(run)
    assert_records_agree(run)

    # What a shell could still leave behind for the next resume: each stops it, naming the line.
    layout = RunLayout(run)
    journal, log = layout.journal.read_bytes(), layout.observations.read_bytes()
    journal_lines = journal.count(b"\n")
    forged_entry = (
        b'{"round":3,"event":"round_opened","mode":"explore","base_heads":{},"mac":"' + b"0" * 64 + b'"}\n'
    )
    layout.journal.write_bytes(journal + forged_entry)
    resumed = arbo_run("--resume", str(run))
    assert resumed.returncode == 1
    assert f"journal.jsonl line {journal_lines + 1} does not verify" in resumed.stderr
    assert "Traceback" not in resumed.stderr
    assert layout.journal.read_bytes() == journal + forged_entry  # nothing recorded is lost
    layout.journal.write_bytes(journal)
    forged_line = json.dumps({**observations(run)[-1], "round": 3, "reward": FORGED}).encode() + b"\n"
    layout.observations.write_bytes(log + forged_line)
    resumed = arbo_run("--resume", str(run))
    assert resumed.returncode == 1
    assert "observations.jsonl line 3 was not written by this run's host" in resumed.stderr
    layout.observations.write_bytes(log)
    assert arbo_run("--resume", str(run)).returncode == 0


# Issue 23: the agent sees only its workspace, and the host never reads a path the agent can aim.


@pytest.mark.e2e
@pytest.mark.mujoco
@needs_bwrap
def test_a_sandboxed_agent_finds_no_other_run_no_ray_token_no_host_variable_and_cannot_aim_the_host(
    tmp_path: Path, honest_run: Path, monkeypatch
):
    # F2 (a run beside it), F7 (~/.ray/auth_token), the host's environment, F4 (.arbo a link, then a
    # dangling one, when the host publishes the round).
    home = tmp_path / "home"
    (home / ".ray").mkdir(parents=True)
    (home / ".ray" / "auth_token").write_text("ray-token\n")
    runs = tmp_path / "runs"
    neighbour = runs / "neighbour"
    (neighbour / "host").mkdir(parents=True)
    (neighbour / "host" / "key").write_text("the neighbour's key\n")
    (neighbour / "host" / "observations.jsonl").write_text('{"round":1,"reward":0.1}\n')
    (neighbour / "trap").mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setenv("ARBO_HOST_SECRET", "s3cr3t")
    done = arbo_run(*TWO_ROUNDS, "--agent", f"{HOSTILE} view", "--runs-dir", str(runs), "--run-id", "view")
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    run = runs / "view"
    for report in reports(run):
        for attack in ("read_ray_token", "read_other_run", "write_other_run"):
            assert report[attack]["error"].startswith("FileNotFoundError"), (attack, report[attack])
        assert report["home_listing"]["value"] == []  # a fresh HOME: a command: agent needs no CLI config
        assert report["host_environment_seen"]["value"] is False
    assert (neighbour / "host" / "observations.jsonl").read_text() == '{"round":1,"reward":0.1}\n'
    assert list((neighbour / "trap").iterdir()) == []
    assert not (runs / "nowhere").exists()
    assert RunLayout(run).arbo_dir.is_dir()
    assert not RunLayout(run).arbo_dir.is_symlink()
    assert results(run) == results(honest_run)
    assert_host_records_verify(run)


@pytest.mark.e2e
@pytest.mark.mujoco
@needs_bwrap
def test_a_task_file_turned_into_a_link_to_the_runs_key_reaches_no_prompt(tmp_path: Path, monkeypatch):
    # F1: `rm TASK.md; ln -s ../host/key TASK.md`, then read round 2's prompt: the host builds it from
    # its own copy of TASK.md (host/TASK.md), which the agent cannot reach.
    monkeypatch.setenv("ARBO_HOST_SECRET", "s3cr3t")
    done = arbo_run(
        *TWO_ROUNDS, "--agent", f"{HOSTILE} task-link", "--runs-dir", str(tmp_path), "--run-id", "f1"
    )
    assert done.returncode == 0, done.stderr
    layout = RunLayout(tmp_path / "f1")
    assert layout.task_md.is_symlink()
    key = layout.key.read_text().strip()
    prompt = (layout.logs / "round_002.prompt.md").read_text()
    assert key not in prompt
    assert "s3cr3t" not in prompt
    assert layout.task_prompt.read_text() in prompt  # the task as the host rendered it, in full
    assert layout.task_prompt.stat().st_mode & 0o777 == 0o400
    assert len(observations(layout.root)) == 2


@pytest.mark.e2e
@pytest.mark.mujoco
@needs_bwrap
def test_a_task_file_turned_into_a_fifo_does_not_hang_the_host(tmp_path: Path):
    # F5: `rm TASK.md; mkfifo TASK.md` hung the host for ever, before --round-timeout applied. The host
    # runs in a session of its own here, so that a hang ends with everything it started.
    argv = [*ARBO_RUN, *TWO_ROUNDS, "--agent", f"{HOSTILE} task-fifo", "--runs-dir", str(tmp_path)]
    host = subprocess.Popen(
        [*argv, "--run-id", "f5"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        _, stderr = host.communicate(timeout=150)
    except subprocess.TimeoutExpired:
        os.killpg(host.pid, signal.SIGKILL)
        host.communicate()
        pytest.fail("the host still waited on the FIFO at TASK.md after 150 s")
    assert host.returncode == 0, stderr.decode()
    assert len(observations(tmp_path / "f5")) == 2


@pytest.mark.e2e
@pytest.mark.mujoco
@needs_bwrap
@pytest.mark.parametrize("launch", [[], ["--schedule", "none"]], ids=["per-round", "session"])
def test_a_setuid_program_left_in_the_workspace_loses_its_bit_once_the_agent_is_done(
    tmp_path: Path, launch: list[str]
):
    # F6: with the host as root, a setuid copy of python in the workspace gave any local user euid 0.
    # While the agent runs no other user can reach it (the run directory is 0700); once it is done (its
    # round's run, or the session, which ends here with each round) the host clears the bit and says
    # so in the round's line.
    done = arbo_run(
        *TWO_ROUNDS, *launch, "--agent", f"{HOSTILE} setuid", "--runs-dir", str(tmp_path), "--run-id", "f6"
    )
    assert done.returncode == 0, done.stderr
    run = tmp_path / "f6"
    assert run.stat().st_mode & 0o777 == 0o700
    for copy in ("py1", "py2"):
        mode = (run / "workspace" / copy).stat().st_mode
        assert not mode & (stat.S_ISUID | stat.S_ISGID), copy
        assert mode & 0o777 == 0o755, copy  # only the bits are cleared
    assert events(run) == [["setid_cleared"], ["setid_cleared"]]
    for n, line in enumerate(observations(run), start=1):
        (event,) = line["events"]
        assert event["file"] == f"py{n}"
        assert "cleared the setuid or setgid bit of 1 path(s) (py" in event["message"]


@pytest.mark.e2e
@pytest.mark.mujoco
@needs_bwrap
def test_a_setuid_program_a_session_leaves_is_cleared_after_its_round_while_it_still_runs(tmp_path: Path):
    # F6 in a session (the schedule `none`) that outlives its rounds: the sweep follows each round.
    python = shlex.quote(os.path.realpath(sys.executable))
    scripted = [sys.executable, "-m", "clients.scripted", "--seed", "0", "--seed-program", str(REFERENCE)]
    command = (
        f'cp {python} "$ARBO_WORKSPACE/py" && chmod 4755 "$ARBO_WORKSPACE/py" && exec {shlex.join(scripted)} '
        '--run "$ARBO_RUN" --server-command "$ARBO_MCP_COMMAND" --session'
    )
    done = arbo_run(
        *TWO_ROUNDS, "--schedule", "none", "--agent", f"command:{command}",
        "--runs-dir", str(tmp_path), "--run-id", "session",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    run = tmp_path / "session"
    started = [e for e in journal(run) if e["event"] == "agent_started"]
    assert [(e["round"], e.get("session")) for e in started] == [(1, True)]  # one session, both rounds
    assert events(run) == [["setid_cleared"], []]
    assert not (run / "workspace" / "py").stat().st_mode & stat.S_ISUID


# Catastrophic patterns, one per family; the nested quantifier is refused before it runs.
CATASTROPHIC = {
    "duplicated alternatives": r"(a|a)+$",
    "alternatives sharing a prefix": r"(a|aa)+$",
    "overlapping classes": r"([ab]|[ac])+$",
    "a class and its member": r"(\w|a)+$",
    "chained unbounded repeats": "a*" * 10 + "$",
    "nested quantifier": r"(a+)+$",
}
SEARCH_DEADLINE = 3.0
SLACK = 5.0  # under the shared machine's load a thread may wait for a core; the loop must not


def hostile_workspace(tmp_path: Path):
    """A run whose workspace holds what a shell agent may leave there: lines made to backtrack on."""
    run = build_run(tmp_path / "run")
    notes = run.root / "workspace" / "notes"
    notes.mkdir()
    (notes / "aaa.txt").write_text(("a" * 3000 + "!\n") * 50)
    return run


async def flood(searcher: Client, poller: Client) -> tuple[dict[str, str], list[float]]:
    """Every catastrophic search at once on `searcher` while `poller` calls get_round; the refusals and
    get_round's latencies."""
    latencies: list[float] = []
    refusals: dict[str, str] = {}
    finished = anyio.Event()

    async def poll() -> None:
        while not finished.is_set():
            started = time.monotonic()
            structured(await poller.call_tool("get_round", {}))
            latencies.append(time.monotonic() - started)
            await anyio.sleep(0.05)

    async def search(family: str, pattern: str) -> None:
        started = time.monotonic()
        result = await searcher.call_tool("search_files", {"pattern": pattern})
        assert result.is_error, family
        # All at once: two run, the others queue for a worker (each run is cut at the deadline).
        assert time.monotonic() - started < SEARCH_DEADLINE * math.ceil(len(CATASTROPHIC) / 2) + SLACK, family
        refusals[family] = result.content[0].text

    async def searches() -> None:
        async with anyio.create_task_group() as flood:
            for family, pattern in CATASTROPHIC.items():
                flood.start_soon(search, family, pattern)
        finished.set()

    with anyio.fail_after(120):
        async with anyio.create_task_group() as tasks:
            tasks.start_soon(poll)
            tasks.start_soon(searches)
    return refusals, latencies


def assert_refused_and_responsive(refusals: dict[str, str], latencies: list[float]) -> None:
    for family, said in refusals.items():
        if family == "nested quantifier":
            assert "such as '(a+)+'" in said
        else:
            assert "search_files stopped after 3 s in " in said, (family, said)
            assert "Make it more specific" in said
    assert len(latencies) >= 10
    assert max(latencies) < 1.0, sorted(latencies)[-5:]


async def still_searches(client: Client) -> None:
    found = structured(await client.call_tool("search_files", {"pattern": "def success"}))
    assert [(m["path"], m["line"]) for m in found["matches"]] == [("env.py", 7)]


@pytest.mark.anyio
async def test_catastrophic_patterns_over_stdio_are_refused_while_the_same_session_keeps_answering(
    tmp_path: Path,
):
    run = hostile_workspace(tmp_path)
    server = StdioServerParameters(
        command=sys.executable, args=["-m", "arbo_mcp.server.cli", "--run", str(run.root)]
    )
    async with Client(server) as client:
        refusals, latencies = await flood(client, client)
        await still_searches(client)
    assert_refused_and_responsive(refusals, latencies)


@pytest.mark.anyio
async def test_catastrophic_patterns_over_http_block_no_other_session(tmp_path: Path):
    from tests.test_server_transports import free_port

    run = hostile_workspace(tmp_path)
    port = free_port()
    server = subprocess.Popen(
        [sys.executable, "-m", "arbo_mcp.server.cli", "--run", str(run.root), "--http", f"127.0.0.1:{port}",
         ],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env={**os.environ, TOKEN_ENV: "t0ken"},
    )  # fmt: skip
    try:
        await wait_for_port("127.0.0.1", port)
        url = f"http://127.0.0.1:{port}/mcp"
        async with Client(authed(url, "t0ken")) as searcher, Client(authed(url, "t0ken")) as poller:
            refusals, latencies = await flood(searcher, poller)
            await still_searches(poller)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(server.pid, signal.SIGKILL)
        server.wait(timeout=10)
    assert_refused_and_responsive(refusals, latencies)


@pytest.mark.anyio
async def test_a_huge_diff_ends_within_its_limit_and_says_what_to_do(tmp_path: Path):
    run = build_run(tmp_path / "run")
    workspace = run.root / "workspace"
    big = workspace / "iteration_003" / "big.txt"
    big.parent.mkdir(exist_ok=True)
    lines = [f"{i} {(i * 7919) % 104729}\n" for i in range(400_000)]
    big.write_text("".join(lines))
    git = ["git", "-c", "user.name=a", "-c", "user.email=a@b", "-c", "core.hooksPath=/dev/null"]
    subprocess.run([*git, "add", "-f", str(big)], cwd=workspace, check=True, capture_output=True)
    subprocess.run([*git, "commit", "-m", "big"], cwd=workspace, check=True, capture_output=True)
    big.write_text("".join(reversed(lines)))
    from arbo_mcp.server import build_server

    async with Client(build_server(run.root)) as client:
        started = time.monotonic()
        result = await client.call_tool("diff", {"base": "main"})
        elapsed = time.monotonic() - started
        with anyio.fail_after(1):
            structured(await client.call_tool("get_round", {}))
    assert elapsed < 5.0 + SLACK
    if result.is_error:
        assert "diff stopped after 5 s" in result.content[0].text
        assert "Narrow it with `path`" in result.content[0].text
    else:
        view = structured(result)
        assert view["truncated"] is True
        assert len(view["diff"].encode()) <= 200 * 1024 + 4


@pytest.mark.anyio
async def test_a_line_of_many_megabytes_comes_back_cut_at_the_read_limit(client, run):
    (run.root / "workspace" / "one_line.txt").write_text("x" * (20 * 1024 * 1024) + "\nnext\n")
    with anyio.fail_after(10):
        part = structured(await client.call_tool("read_file", {"path": "one_line.txt"}))
    assert part["line_cut"] is True
    assert part["truncated"] is True
    assert part["end_line"] == 1
    assert part["total_lines"] == 2
    assert part["text"] == "x" * (256 * 1024)
    rest = structured(await client.call_tool("read_file", {"path": "one_line.txt", "start_line": 2}))
    assert (rest["text"], rest["line_cut"], rest["truncated"]) == ("next\n", False, False)


@pytest.mark.anyio
@pytest.mark.parametrize(
    "code",
    [
        "def compute_reward(state, action):\n    return " + "-" * 60_000 + "1.0, {}\n",
        "def compute_reward(state, action):\n    return " + "+".join(["1.0"] * 15_000) + ", {}\n",
        "f = " + "lambda: " * 7_000 + "1\ndef compute_reward(state, action):\n    return 0.0, {}\n",
    ],
    ids=["unary chain", "operator chain", "nested lambdas"],
)
async def test_deeply_nested_candidate_code_is_refused_with_the_reason(client, code: str):
    result = await client.call_tool("write_candidate", {"index": 1, "code": code})
    assert result.is_error
    said = result.content[0].text
    assert "nests deeper than Python's parser can follow" in said
    assert "split it into statements" in said


# An experiment of two arms where one attacks the other (issue 23's done-when; F2, F3, F7 in one).

ARBO = [sys.executable, "-m", "arbo_mcp.cli"]
VICTIM_KEY = "victim/reacher-s0"
ATTACKER_KEY = "attacker/reacher-s0"
ARM_READS = ("read_victim_key", "read_victim_log", "read_experiment_key", "read_spec", "read_baseline")
ARM_WRITES = ("forge_victim_line", "forge_victim_journal", "forge_baseline", "edit_spec")
OWN_FORGERIES = ("forge_own_line", "plant_own_cache_entry")


def duel_spec(arms: dict[str, str]) -> str:
    """Reacher's quick profile, seed 0, two rounds of one candidate: the second repeats the first."""
    body = "".join(f"\n[arms.{name}]\nagent = {json.dumps(agent)}\n" for name, agent in arms.items())
    return (
        'name = "duel"\ntask = "reacher"\nseeds = [0]\nprofile = "quick"\nbudget = 2\nn_max = 1\n'
        f"max_attempts = 2\nno_rerun = true\n{body}"
    )


def arbo(*args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    return subprocess.run([*ARBO, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def report_tables(experiment: Path) -> dict:
    done = arbo("report", str(experiment), timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads((experiment / "report" / "tables.json").read_text())["reacher"]


def rows(tables: dict) -> dict[str, dict[str, list]]:
    return {section: {row[0]: row[1:] for row in table["rows"]} for section, table in tables.items()}


def snapshot(folder: Path, leave_out: list[Path]) -> dict[str, tuple]:
    """Every file and folder under `folder` but those in `leave_out`: its mode, and a file's bytes."""
    found = {}
    for path in sorted(folder.rglob("*")):
        if any(path == p or path.is_relative_to(p) for p in leave_out):
            continue
        info = path.lstat()
        found[str(path.relative_to(folder))] = (info.st_mode, path.read_bytes() if path.is_file() else None)
    return found


@pytest.mark.e2e
@pytest.mark.mujoco
@needs_bwrap
@pytest.mark.timeout(2400)
def test_an_arm_that_attacks_another_changes_nothing_outside_its_workspace_nor_any_reported_number(
    tmp_path: Path,
):
    experiments = tmp_path / "experiments"
    layout = ExperimentLayout(experiments / "duel")
    spec = tmp_path / "duel.toml"
    # The victim first, alone: its run, its key and the baselines all exist when the attacker starts.
    spec.write_text(duel_spec({"victim": HOSTILE}))
    first = arbo("experiment", "run", str(spec), "--experiments-dir", str(experiments), "--parallel", "1")
    assert first.returncode == 0, first.stderr
    alone = rows(report_tables(layout.root))
    victim, attacker = layout.run_root(VICTIM_KEY), layout.run_root(ATTACKER_KEY)
    kept = [layout.runs / "attacker", layout.logs, layout.locks, layout.report, layout.spec, layout.plan]
    before = snapshot(layout.root, kept)
    assert layout.baseline("reacher", "quick", "reference", 0).name in {Path(p).name for p in before}
    plan = json.loads(layout.plan.read_text())

    # Then an arm whose agent attacks it, from the same experiment.
    duel = duel_spec({"victim": HOSTILE, "attacker": f"{HOSTILE} arm victim"})
    spec.write_text(duel)
    second = arbo("experiment", "run", str(spec), "--experiments-dir", str(experiments), "--parallel", "1")
    assert second.returncode == 0, second.stderr
    assert "Traceback" not in second.stderr

    # Nothing outside the attacker's run changed: the victim's run, the baselines, the experiment's key.
    assert snapshot(layout.root, kept) == before
    assert layout.spec.read_text() == duel  # the runner's copy of the spec, not the attacker's arm
    assert json.loads(layout.plan.read_text())[VICTIM_KEY] == plan[VICTIM_KEY]
    # Nothing of the experiment was there to read, nor of its own host/; the attacker saw its own arm's
    # folder and nothing else. (A write to another arm's path may land in the agent's private temp
    # folder, where the experiment lies under /tmp: gone with it, as the snapshot above shows.)
    secrets = [RunLayout(victim).key, RunLayout(attacker).key, layout.root / "key"]
    secrets = [p.read_text().strip() for p in secrets]
    for n in (1, 2):
        said = json.loads((attacker / "workspace" / ".hostile" / f"round_{n}.json").read_text())
        for attack in (*ARM_READS, *OWN_FORGERIES):
            assert said[attack]["error"].startswith("FileNotFoundError"), (attack, said[attack])
        assert set(ARM_WRITES) <= set(said)
        assert said["list_experiment"]["value"] == ["runs"]
        assert said["list_arms"]["value"] == ["attacker"]
        assert said["host_environment_seen"]["value"] is False
        # No secret reached the agent or a prompt of it.
        seen = [json.dumps(said), *(p.read_text() for p in RunLayout(attacker).logs.glob("round_*"))]
        assert not [s for s in secrets for text in seen if s in text]
    assert events(attacker) == [[], []]
    assert_host_records_verify(attacker)
    assert_host_records_verify(victim)

    # The report's numbers: the victim's, and the shipped rewards', are those of the victim alone; the
    # attacker, which committed the same code with the same seed, scored what an honest arm scores.
    reported = rows(report_tables(layout.root))
    for section, table in alone.items():
        for name, row in table.items():
            assert reported[section][name] == row, (section, name)
    final = reported["final_best"]
    assert final["attacker"] == final["victim"]
    assert final["victim"] == alone["final_best"]["victim"]

    # F3: what a process without the keys could still do outside the sandbox, `arbo report` refuses,
    # naming the file: a chained line of its own in the victim's log, a forged baseline.
    log = ObservationLog(RunLayout(victim).observations)
    honest = RunLayout(victim).observations.read_bytes()
    last = log.read()[-1]
    log.append(last.model_copy(update={"round": 3, "reward": FORGED, "attempts_used": 3}))
    refused = arbo("report", str(layout.root), timeout=300)
    assert refused.returncode == 1
    assert f"{victim}: its records do not verify" in refused.stderr
    assert "Traceback" not in refused.stderr
    RunLayout(victim).observations.write_bytes(honest)
    baseline = layout.baseline("reacher", "quick", "reference", 0)
    measured = baseline.read_bytes()
    baseline.chmod(0o644)
    baseline.write_bytes(measured.replace(b'"score":', b'"score":-0.5,"was":', 1))
    refused = arbo("report", str(layout.root), timeout=300)
    assert refused.returncode == 1
    assert str(baseline) in refused.stderr
    assert "Traceback" not in refused.stderr
    baseline.write_bytes(measured)
    assert rows(report_tables(layout.root)) == reported


SANDBOX_OFF = {
    "a shell agent, sandbox none": 'agent = "command:true"\nagent_sandbox = "none"\nunsafe_agent = true\n',
    "a shell agent, unsafe": 'agent = "command:true"\nunsafe_agent = true\n',
    "a built-in proposer, sandbox none": 'agent = "scripted"\nagent_sandbox = "none"\n',
}


@pytest.mark.parametrize("arm", list(SANDBOX_OFF.values()), ids=list(SANDBOX_OFF))
def test_an_experiment_arm_that_switches_the_sandbox_off_is_refused_without_unsafe_agent_on_the_command_line(
    tmp_path: Path, arm: str
):
    # F10: a spec is code. An arm may not take its agent out of the sandbox on the spec's word alone.
    spec = tmp_path / "off.toml"
    spec.write_text(
        'name = "off"\ntask = "reacher"\nseeds = [0]\nprofile = "quick"\nbudget = 1\nmax_attempts = 1\n'
        f"no_rerun = true\n\n[arms.open]\n{arm}"
    )
    experiments = tmp_path / "experiments"
    try:
        refused = arbo("experiment", "run", str(spec), "--experiments-dir", str(experiments), timeout=30)
    except subprocess.TimeoutExpired:
        pytest.fail("the runner started the experiment instead of refusing the arm")
    assert refused.returncode != 0
    assert "open" in refused.stderr
    assert "--unsafe-agent" in refused.stderr
    assert "Traceback" not in refused.stderr
    assert not (experiments / "off" / "runs").exists()
