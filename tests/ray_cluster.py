"""A real Ray cluster on loopback for the tests and the benchmark, stopped by process id.

Ray replaces `--node-ip-address 127.0.0.1` by the machine's own address, so the head, the worker
nodes and every driver run inside one network namespace of their own that has only `lo` (made with
`unshare --net`, entered with `nsenter`; needs root): the cluster reaches nothing outside, nothing
outside reaches it, and its ports clash with nobody's. Token authentication is on, with a token of
its own. Every node is a `ray start --block` process: SIGTERM stops it and the processes it started.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RAY = str(Path(sys.executable).with_name("ray"))
PORT = 6379
ADDRESS = f"127.0.0.1:{PORT}"


def available() -> str | None:
    """Why a loopback cluster cannot run here, or None."""
    if os.geteuid() != 0:
        return "needs root for a network namespace of its own"
    if not shutil.which("unshare") or not shutil.which("nsenter") or not shutil.which("ip"):
        return "needs util-linux unshare and nsenter, and iproute2 ip"
    try:
        import ray  # noqa: F401
    except ImportError:
        return "needs the ray extra: pip install -e '.[ray]'"
    return None


def children(pid: int) -> list[int]:
    """Every descendant of `pid`."""
    parents: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            ppid = int(stat.rpartition(")")[2].split()[1])
            parents.setdefault(ppid, []).append(int(entry))
    found, todo = [], [pid]
    while todo:
        for child in parents.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


class Node:
    """One `ray start --block` process (a head or a worker node) and its log."""

    def __init__(self, proc: subprocess.Popen, log: Path, cpus: int):
        self.proc, self.log, self.cpus = proc, log, cpus

    @property
    def raylet(self) -> int | None:
        return next((p for p in children(self.proc.pid) if "/raylet/raylet " in cmdline(p)), None)

    @property
    def node_id(self) -> str | None:
        raylet = self.raylet
        args = cmdline(raylet).split() if raylet else []
        return next((a.split("=", 1)[1] for a in args if a.startswith("--node_id=")), None)

    def workers(self) -> list[int]:
        """The Ray worker processes of this node (those running a task show `ray::<name>`)."""
        raylet = self.raylet
        if raylet is None:
            return []
        return [p for p in children(raylet) if cmdline(p).startswith(("ray::", "ray_"))]

    def processes(self) -> list[int]:
        return [self.proc.pid, *children(self.proc.pid)] if self.proc.poll() is None else []


class LoopbackCluster:
    """`start()` a head, `add_node()` workers, `env()` for drivers, `close()` stops them all."""

    def __init__(self) -> None:
        reason = available()
        if reason:
            raise RuntimeError(reason)
        # Short: Ray's unix sockets live under the temp dir and their paths must stay under 108 bytes.
        self.base = Path(tempfile.mkdtemp(prefix="arbo-ray-", dir="/tmp"))
        self.base.chmod(0o711)  # the sandbox's unprivileged user has its home under the scratch root
        self.scratch = self.base / "scratch"
        token = self.base / "token"
        token.write_text(secrets.token_hex(32))
        token.chmod(0o600)
        self.token = token
        self.nodes: list[Node] = []
        self.head: Node | None = None
        self.holder = subprocess.Popen(["unshare", "--net", "--", "sleep", "infinity"])
        # The links' targets (`net:[inode]`), not their resolved paths: those hold the pids and always
        # differ, so `lo` was set up in whichever namespace the holder was in yet, sometimes ours, and
        # the cluster's stayed down (its GCS listening, nothing able to reach it).
        self._wait(
            lambda: os.readlink(f"/proc/{self.holder.pid}/ns/net") != os.readlink("/proc/self/ns/net"),
            10,
            "the network namespace",
        )
        subprocess.run(self.enter("ip", "link", "set", "lo", "up"), check=True)
        shown = subprocess.run(
            self.enter("ip", "link", "show", "lo"), check=True, capture_output=True, text=True
        )
        if ",UP" not in shown.stdout:
            raise RuntimeError(f"the cluster's loopback is not up: {shown.stdout.strip()}")

    def enter(self, *command: str) -> list[str]:
        """`command` run inside the cluster's network namespace."""
        return ["nsenter", "--target", str(self.holder.pid), "--net", "--", *command]

    def env(self, **extra: str) -> dict[str, str]:
        """The environment of a node or a driver: the token, the scratch root, Ray's files in `base`
        (a driver adds RAY_ADDRESS=ADDRESS or passes the address)."""
        env = {
            **os.environ,
            "HOME": str(self.base / "home"),
            "RAY_TMPDIR": str(self.base / "t"),
            "RAY_AUTH_MODE": "token",
            "RAY_AUTH_TOKEN_PATH": str(self.token),
            "RAY_USAGE_STATS_ENABLED": "0",
            "ARBO_SCRATCH": str(self.scratch),
            **extra,
        }
        return env

    def start(self, cpus: int = 1) -> Node:
        self.head = self._node(["--head", f"--port={PORT}", "--include-dashboard=false"], cpus, "head")
        return self.head

    def add_node(self, cpus: int = 1) -> Node:
        return self._node([f"--address={ADDRESS}"], cpus, f"node{len(self.nodes)}")

    def _node(self, args: list[str], cpus: int, name: str) -> Node:
        (self.base / "home").mkdir(exist_ok=True)
        log = self.base / f"{name}.{len(self.nodes)}.log"
        with log.open("wb") as out:
            proc = subprocess.Popen(
                self.enter(
                    RAY,
                    "start",
                    *args,
                    f"--num-cpus={cpus}",
                    f"--temp-dir={self.base / 't'}",
                    "--disable-usage-stats",
                    "--block",
                ),
                stdout=out,
                stderr=subprocess.STDOUT,
                env=self.env(),
                start_new_session=True,
            )
        node = Node(proc, log, cpus)
        self.nodes.append(node)
        try:
            self._wait(
                lambda: "Ray runtime started" in log.read_text(errors="replace") or proc.poll() is not None,
                300,  # 10-16 s here on a quiet machine; minutes under a load of 16 on 2 cores
                f"ray start ({name})",
            )
        except TimeoutError as exc:
            raise TimeoutError(
                f"{exc}:\n{log.read_text(errors='replace')[-1500:]}{self._gcs_log()}"
            ) from None
        if proc.poll() is not None:
            raise RuntimeError(f"ray start ({name}) failed:\n{log.read_text(errors='replace')[-3000:]}")
        return node

    def _gcs_log(self) -> str:
        logs = sorted((self.base / "t").glob("session_*/logs/gcs_server*"))
        processes = [cmdline(p)[:100] for n in self.nodes for p in n.processes()]
        tails = "".join(f"\n--- {p.name}:\n{p.read_text(errors='replace')[-1500:]}" for p in logs)
        return f"\n--- processes: {processes}{tails}"

    def stop(self, node: Node, timeout: float = 60.0) -> None:
        """SIGTERM to the node's `ray start --block`; whatever is left after `timeout` is SIGKILLed."""
        if node.proc.poll() is None:
            pids = node.processes()
            node.proc.send_signal(signal.SIGTERM)
            with contextlib.suppress(subprocess.TimeoutExpired):
                node.proc.wait(timeout=timeout)
            for pid in pids:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            node.proc.wait(timeout=10)
        if node in self.nodes:
            self.nodes.remove(node)
        if node is self.head:
            self.head = None

    def close(self, keep: bool = False) -> None:
        for node in [n for n in self.nodes if n is not self.head] + ([self.head] if self.head else []):
            self.stop(node)
        self.holder.kill()
        self.holder.wait(timeout=10)
        if not keep:
            shutil.rmtree(self.base, ignore_errors=True)

    @staticmethod
    def _wait(condition, seconds: float, what: str) -> None:
        deadline = time.monotonic() + seconds
        while not condition():
            if time.monotonic() > deadline:
                raise TimeoutError(f"{what}: not ready within {seconds:g} s")
            time.sleep(0.2)

    def __enter__(self) -> LoopbackCluster:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()
