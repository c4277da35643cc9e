"""The env's side of the episode processes: the per-process host, and one open episode.

Each traffic episode runs in a process of its own, forked by a clean host (tasks/traffic/host.py says
why: SUMO's outcome depends on memory addresses, so a simulation never runs twice in one process). A
process that runs traffic episodes starts one host on first use and keeps it until it exits; episodes of
several envs may run at once, each in its own process.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import socket
import subprocess
import sys
import threading
import weakref
from multiprocessing.connection import Connection
from pathlib import Path

from tasks.errors import TaskError
from tasks.traffic import protocol as p
from tasks.traffic.host import THREAD_VARIABLES
from tasks.traffic.networks import sumo_home

_ROOT = Path(__file__).resolve().parents[2]
"""The folder holding the `tasks` package, so that the host imports this very code."""
HOST_EXIT_SECONDS = 60
"""How long closing waits for the host to reap its episode processes before killing it."""


class Host:
    """One host process of this process; `open` starts an episode process with a request."""

    def __init__(self) -> None:
        ours, theirs = socket.socketpair()
        env = {**os.environ, "SUMO_HOME": str(sumo_home()), **dict.fromkeys(THREAD_VARIABLES, "1")}
        env["PYTHONPATH"] = os.pathsep.join(part for part in (str(_ROOT), env.get("PYTHONPATH")) if part)
        # The host's stdout is this process's stderr: libsumo and SUMO print, and a learner's stdout is
        # its event stream.
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tasks.traffic.host", str(theirs.fileno())],
            pass_fds=[theirs.fileno()],
            stdin=subprocess.DEVNULL,
            stdout=2,
            env=env,
        )
        theirs.close()
        self._control = ours
        self._ready = False
        self._episodes: weakref.WeakSet[Episode] = weakref.WeakSet()
        self._lock = threading.Lock()

    def wait_ready(self) -> None:
        """Wait for the host to have imported what episodes need (its one byte); raises if it died."""
        with self._lock:
            self._wait_ready()

    def _wait_ready(self) -> None:
        if not self._ready:
            if self._control.recv(1) != b"R":
                raise TaskError(
                    f"the traffic host process did not start (exit status {self.proc.wait()}); its error is on "
                    "this process's stderr"
                )
            self._ready = True

    def open(self, request: p.EpisodeRequest) -> Episode:
        ours, theirs = socket.socketpair()
        with self._lock:
            try:
                self._wait_ready()
                socket.send_fds(self._control, [b"E"], [theirs.fileno()])
            except OSError as exc:
                raise TaskError(
                    f"the traffic host process is gone (exit status {self.proc.poll()}): {exc}"
                ) from None
            finally:
                theirs.close()
        episode = Episode(Connection(ours.detach()))
        self._episodes.add(episode)
        p.send(episode.conn, request)
        return episode

    def alive(self) -> bool:
        return self.proc.poll() is None

    def close(self) -> None:
        """End every open episode, then the host, and reap it (its CPU then counts in our children's)."""
        for episode in list(self._episodes):
            episode.close()
        self._control.close()
        try:
            self.proc.wait(HOST_EXIT_SECONDS)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


class Episode:
    """The env's end of one episode process."""

    def __init__(self, conn: Connection):
        self.conn = conn

    def ask(self, command: p.Message | None = None) -> tuple[p.Message, bytes]:
        """Send `command` (None: only read) and read the reply and its arrays' bytes; a failure of the
        episode raises."""
        try:
            if command is not None:
                p.send(self.conn, command)
            reply, payload = p.receive(self.conn, p.Reply)
        except (EOFError, OSError):
            self.close()
            raise TaskError(
                "the traffic episode's SUMO process ended without replying (its error, if any, is in this "
                "process's stderr)"
            ) from None
        if isinstance(reply, p.Failed):
            self.close()
            raise TaskError(reply.message)
        return reply, payload

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.conn.close()


_host: Host | None = None
_host_pid = 0
_host_lock = threading.Lock()


def host() -> Host:
    """This process's host, started on first use (again after a fork, or if it died)."""
    global _host, _host_pid
    with _host_lock:
        if _host is None or _host_pid != os.getpid() or not _host.alive():
            if _host is None:
                atexit.register(close_host)
            _host, _host_pid = Host(), os.getpid()
        return _host


def close_host() -> None:
    global _host
    with _host_lock:
        if _host is not None and _host_pid == os.getpid():
            _host.close()
        _host = None
