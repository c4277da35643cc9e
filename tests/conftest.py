from __future__ import annotations

import json
import os
import select
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

import oracle

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = (ROOT / "tasks" / "reacher" / "reference_reward.py").read_text()
SPARSE = (ROOT / "tasks" / "reacher" / "sparse_reward.py").read_text()

# Tight limits keep the hostile candidates' tests short; training-length limits stay the defaults'.
TIGHT = oracle.SandboxLimits(call_seconds=3.0, load_seconds=10.0, memory_mb=768)


def quick(code: str, file: str = "reward1.py", *, cache=None, progress=None, **job) -> oracle.CandidateResult:
    """One real evaluation of `code` on Reacher's quick profile (`job`: more CandidateJob fields)."""
    job.setdefault("limits", TIGHT)
    candidate = oracle.CandidateJob(task_id="reacher", code=code, file=file, seed=0, profile="quick", **job)
    return oracle.evaluate(candidate, cache=cache, progress=progress)


def jobs_of(
    task_id: str, candidates, seed: int = 0, profile: str = "quick", **job
) -> list[oracle.CandidateJob]:
    """A round's jobs: one per (file, code) of `candidates`, the rest alike."""
    return [
        oracle.CandidateJob(task_id=task_id, code=code, file=file, seed=seed, profile=profile, **job)
        for file, code in candidates
    ]


@pytest.fixture(scope="session")
def reference_result() -> oracle.CandidateResult:
    return quick(REFERENCE, file="reference_reward.py")


def processes_with(marker: str) -> list[int]:
    """Pids whose command line contains `marker`."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                cmdline = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if marker in cmdline:
                found.append(int(entry))
    return found


needs_namespaces = pytest.mark.skipif(
    not oracle.namespaces_available(), reason="needs root and util-linux unshare (namespaces sandbox)"
)


@pytest.fixture(scope="session")
def finished_run(tmp_path_factory) -> Path:
    """A real finished search: `arbo run` on Reacher's quick profile with the scripted proposer, 2 samples."""
    runs = tmp_path_factory.mktemp("runs")
    done = subprocess.run(
        [sys.executable, "-m", "arbo_mcp.cli", "run", "--task", "reacher", "--agent", "scripted",
         "--profile", "quick", "--budget", "2", "--n-max", "2", "--runs-dir", str(runs), "--run-id", "done"],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return runs / "done"


# MCP server tests: a real run directory per test and an in-process client session on it.


@pytest.fixture
def anyio_backend():
    return "asyncio"


@pytest.fixture
def run(tmp_path: Path):
    from server_fixtures import build_run

    return build_run(tmp_path / "run")


@pytest.fixture
async def client(run):
    from mcp import Client

    from arbo_mcp.server import build_server

    async with Client(build_server(run.root)) as session:
        yield session


# A local Chat Completions server (tests/chat_server.py) for the OpenAI-compatible loop and the host.
CHAT_SERVER = Path(__file__).with_name("chat_server.py")


@dataclass
class ChatServer:
    url: str
    record: Path

    def requests(self) -> list[dict]:
        return [json.loads(line) for line in self.record.read_text().splitlines()]

    def answered(self) -> list[dict]:
        return [r for r in self.requests() if r["status"] == 200]

    def usage_sums(self) -> tuple[int, int]:
        usages = [r["response"]["usage"] for r in self.answered()]
        return sum(u["prompt_tokens"] for u in usages), sum(u["completion_tokens"] for u in usages)


@pytest.fixture
def stand_in(tmp_path: Path):
    """Start local stand-ins for hosted APIs (tests/*_server.py: each prints `PORT <n>` once it listens
    and records every request in a JSONL file): `start(script, *options) -> (port, record)`. Every one
    started is killed at teardown."""
    started: list[subprocess.Popen] = []

    def start(script: Path, *options: str) -> tuple[int, Path]:
        record = tmp_path / f"{script.stem}{len(started)}.jsonl"
        record.touch()
        proc = subprocess.Popen(
            [sys.executable, str(script), "--record", str(record), *options],
            stdout=subprocess.PIPE,
            text=True,
        )
        started.append(proc)
        ready, _, _ = select.select([proc.stdout], [], [], 30)
        assert ready, f"{script.name} did not print its port within 30 s"
        line = proc.stdout.readline()
        assert line.startswith("PORT "), f"{script.name} said {line!r}"
        return int(line.split()[1]), record

    yield start
    for proc in started:
        proc.kill()
        proc.wait(timeout=10)
        proc.stdout.close()


@pytest.fixture
def chat_server(stand_in):
    """Start a chat server process with the given options: `start(*options) -> ChatServer`."""

    def start(*options: str) -> ChatServer:
        port, record = stand_in(CHAT_SERVER, *options)
        return ChatServer(f"http://127.0.0.1:{port}/v1", record)

    return start


@pytest.fixture(scope="session")
def cluster():
    """The one real Ray cluster of a test session (tests/ray_cluster.py): a 1-CPU head and a 1-CPU worker
    node on loopback, token auth on. Shared by every `ray` module, since a cluster takes from 10 s to
    minutes to start here; a test that stops nodes starts them again as they were."""
    from tests import ray_cluster

    with ray_cluster.LoopbackCluster() as running:
        running.start(cpus=1)
        running.add_node(cpus=1)
        yield running
