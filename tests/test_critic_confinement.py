"""R*'s model-written critics and modules run confined (clients/baselines/probe.py and confine.py).

Each test is a critic an LLM could write, run through the real probe: a fork bomb, an orphan that
leaves its session, UDP and unix-socket senders, a file reader that quotes what it read, an exec, a
signal to the proposer, a flood of output, a loop past the wall clock. Each ends refused or cut, with
nothing left running, nothing sent and nothing quoted. The honest critics beside them still compute,
with numpy, a preloaded module and a thread.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from arbo_mcp.host.agents import AgentView, agent_sandbox
from clients.baselines import probe
from clients.baselines.confine import ConfinementError, filter_program
from clients.baselines.errors import ProbeError
from tests.conftest import processes_with

LAYOUT = [("gap", [2]), ("action", [1])]
ROWS = [[3.0, 4.0, 0.5], [0.0, 1.0, -0.5]]


def critic(body: str, top: str = "") -> str:
    """A critic whose measure() runs `body` (indented lines) before measuring the gap."""
    inner = "\n".join(f"    {line}" for line in body.splitlines())
    return (
        f"import os, socket, time\nimport numpy as np\n{top}\nMETRICS = {{'gap': 'lower'}}\n\n"
        f"def measure(state, action):\n{inner}\n    return {{'gap': float(np.linalg.norm(state['gap']))}}\n"
    )


def refused(code: str) -> str:
    """The probe's failure for `code`, which must come within seconds."""
    started = time.monotonic()
    with pytest.raises(ProbeError) as failure:
        probe.critic_metrics(code, LAYOUT, ROWS)
    assert time.monotonic() - started < 60
    return str(failure.value)


def test_an_honest_critic_computes_with_numpy_a_preloaded_module_a_thread_and_prints_nothing_back():
    body = (
        "import math, statistics, threading\n"
        "out = []\n"
        "t = threading.Thread(target=lambda: out.append(math.sqrt(4.0)))\n"
        "t.start(); t.join()\n"
        "print('noise ' * 1000)\n"
        "assert out == [2.0] and statistics.mean([1, 3]) == 2"
    )
    assert probe.critic_metrics(critic(body), LAYOUT, ROWS) == {"gap": [5.0, 1.0]}


def test_a_fork_bomb_is_refused_at_the_first_fork():
    # Bounded, so that a regression costs the machine a hundred short-lived processes, not its life.
    said = refused(critic("for _ in range(100):\n    if os.fork() == 0:\n        os._exit(0)"))
    assert said.startswith("PermissionError: [Errno 1] Operation not permitted")
    assert "(at line" in said


def test_a_session_leader_grandchild_cannot_be_made_to_outlive_the_probe():
    # F8: `os.fork(); os.setsid(); time.sleep(...)`, and the same through subprocess and a shell.
    forked = critic("if os.fork() == 0:\n    os.setsid()\n    time.sleep(3307)")
    assert refused(forked).startswith("PermissionError")
    spawned = critic(
        "import subprocess\nsubprocess.Popen(['setsid', 'sleep', '3308'])", top="import subprocess"
    )
    assert refused(spawned).startswith("PermissionError")
    # system() reports the refused fork as a failed status, not an exception.
    shell = critic("status = os.system('setsid sleep 3309 &')\nassert status != 0, status")
    assert probe.critic_metrics(shell, LAYOUT, ROWS) == {"gap": [5.0, 1.0]}
    assert processes_with("sleep 330") == []


def test_exec_is_refused():
    assert refused(critic("os.execv('/bin/true', ['true'])")).startswith("PermissionError")


def test_a_udp_datagram_never_leaves():
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    listener.setblocking(False)
    port = listener.getsockname()[1]
    try:
        body = (
            f"s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\ns.sendto(b'leak', ('127.0.0.1', {port}))"
        )
        assert refused(critic(body)).startswith("PermissionError")
        # Loopback delivers in the sender's own call: once the probe is done, a datagram would be here.
        with pytest.raises(BlockingIOError):
            listener.recvfrom(64)
    finally:
        listener.close()


def test_a_unix_socket_reaches_no_listener(tmp_path: Path):
    path = tmp_path / "proposer.sock"
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(str(path))
    listener.listen()
    listener.setblocking(False)
    abstract = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    abstract.bind(b"\0arbo-critic-test")
    abstract.setblocking(False)
    try:
        connect = f"s = socket.socket(socket.AF_UNIX)\ns.connect({str(path)!r})"
        assert refused(critic(connect)).startswith("PermissionError")
        send = (
            "s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)\ns.sendto(b'leak', b'\\0arbo-critic-test')"
        )
        assert refused(critic(send)).startswith("PermissionError")
        pair = "a, b = socket.socketpair()"
        assert refused(critic(pair)).startswith("PermissionError")
        with pytest.raises(BlockingIOError):
            listener.accept()
        with pytest.raises(BlockingIOError):
            abstract.recv(64)
    finally:
        listener.close()
        abstract.close()


def test_a_tcp_connection_is_refused():
    listener = socket.create_server(("127.0.0.1", 0))
    listener.setblocking(False)
    try:
        body = f"socket.create_connection(('127.0.0.1', {listener.getsockname()[1]}), timeout=5)"
        assert refused(critic(body)).startswith("PermissionError")
        with pytest.raises(BlockingIOError):
            listener.accept()
    finally:
        listener.close()


def test_no_file_can_be_read_so_no_error_quotes_one(tmp_path: Path):
    # F8: the error text quoted up to 1,500 characters of any file the critic read.
    secret = tmp_path / "key"
    secret.write_text("sk-secret-" + "k" * 2000)
    for body in (
        f"raise ValueError(open({str(secret)!r}).read())",
        "raise ValueError(open('/etc/passwd').read())",
        f"raise ValueError(open('/proc/{os.getpid()}/environ').read())",
        "raise ValueError(str(os.listdir('/')))",
    ):
        said = refused(critic(body))
        assert said.startswith("PermissionError"), said
        assert "sk-secret" not in said
        assert "root:" not in said


def test_an_error_message_comes_back_cut_and_with_the_critics_own_lines_only():
    said = refused(critic("raise ValueError('x' * 5000)"))
    assert said.startswith("ValueError: " + "x" * probe.MESSAGE_CHARS + " (at line 7, in measure)")
    assert "x" * (probe.MESSAGE_CHARS + 1) not in said
    assert "Traceback" not in said
    assert "probe.py" not in said


def test_the_proposer_cannot_be_signalled():
    said = refused(critic(f"os.kill({os.getpid()}, 15)"))
    assert said.startswith("PermissionError")


def test_imports_beyond_the_preloaded_modules_are_refused():
    said = refused(critic("", top="import csv"))
    assert "csv" in said


def test_a_loop_past_the_wall_clock_is_killed(monkeypatch):
    monkeypatch.setattr(probe, "WALL_SECONDS", 3.0)
    started = time.monotonic()
    with pytest.raises(ProbeError, match="ran past 3 s"):
        probe.critic_metrics(critic("while True:\n    pass"), LAYOUT, ROWS)
    assert time.monotonic() - started < 30


def test_an_answer_past_its_cap_is_refused(monkeypatch):
    monkeypatch.setattr(probe, "ANSWER_BYTES", 1 << 16)
    # The answer's descriptor is the one the child duplicated from stdout: the lowest free one.
    body = "for fd in range(3, 10):\n    try:\n        os.write(fd, b'1' * (1 << 17))\n    except OSError:\n        pass"
    said = refused(critic(body))
    assert "answered more than" in said


def test_memory_past_the_limit_fails_as_memory(monkeypatch):
    said = refused(critic("x = bytearray(8 << 30)"))
    assert said.startswith("MemoryError")


def test_the_filter_is_written_for_both_architectures_and_refuses_others():
    for machine in ("x86_64", "aarch64"):
        program = filter_program(machine, pid=1)
        assert program[0] == (0x20, 0, 0, 4)  # it looks at the architecture first
        assert program[-1] == (0x06, 0, 0, 0x7FFF0000)  # and allows what it does not name
    with pytest.raises(ConfinementError, match="no seccomp filter is written for the riscv64"):
        filter_program("riscv64")


def test_a_process_with_a_second_thread_is_not_confined(tmp_path: Path):
    script = (
        "import importlib.util, sys, threading\n"
        f"spec = importlib.util.spec_from_file_location('c', {str(Path(probe.__file__).with_name('confine.py'))!r})\n"
        "c = sys.modules['c'] = importlib.util.module_from_spec(spec); spec.loader.exec_module(c)\n"
        "stop = threading.Event(); threading.Thread(target=stop.wait).start()\n"
        "try:\n    c.confine(1 << 30, 10)\nexcept c.ConfinementError as e:\n    print(e)\nstop.set()\n"
    )
    done = subprocess.run([sys.executable, "-I", "-c", script], capture_output=True, text=True, timeout=60)
    assert done.stdout.strip() == "the process has 2 threads; it must have one to be confined"


@pytest.mark.skipif(agent_sandbox.probe().isolation != "bwrap", reason="no bwrap sandbox here")
def test_inside_the_agent_sandbox_where_r_star_runs_the_critics_are_confined_the_same(tmp_path: Path):
    # The proposer runs sandboxed, without root or a writable /proc: no namespace of its own to give.
    run = tmp_path / "runs" / "r"
    (run / "workspace").mkdir(parents=True)
    script = (
        "import json\nfrom clients.baselines import probe\nfrom clients.baselines.errors import ProbeError\n"
        f"LAYOUT, ROWS = {LAYOUT!r}, {ROWS!r}\n"
        "said = {}\n"
        "for name, code in json.loads(input()).items():\n"
        "    try:\n        said[name] = probe.critic_metrics(code, LAYOUT, ROWS)\n"
        "    except ProbeError as error:\n        said[name] = str(error)\n"
        "print(json.dumps(said))\n"
    )
    critics = {
        "honest": critic(""),
        "fork": critic("os.fork()"),
        "udp": critic("socket.socket(socket.AF_INET, socket.SOCK_DGRAM).sendto(b'x', ('127.0.0.1', 9))"),
        "read": critic("raise ValueError(open('/etc/hostname').read())"),
    }
    view = AgentView(run_root=run, workspace=run / "workspace")
    argv = agent_sandbox.wrap([sys.executable, "-c", script], view, run / "workspace")
    done = subprocess.run(
        argv, input=json.dumps(critics), capture_output=True, text=True, timeout=120, cwd=run / "workspace"
    )
    assert done.returncode == 0, done.stderr
    said = json.loads(done.stdout)
    assert said["honest"] == {"gap": [5.0, 1.0]}
    for name in ("fork", "udp", "read"):
        assert said[name].startswith("PermissionError"), (name, said[name])
