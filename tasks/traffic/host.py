"""The clean process that forks one process per traffic episode: `python -m tasks.traffic.host FD`.

Why a process per episode: SUMO's outcome depends on where its objects lie in memory. Measured on
cologne1 (docs/tasks-traffic.md#determinism): a simulation started in a fresh process gives the same
result every time, but one started where an earlier simulation ran and closed (libsumo.start after
libsumo.close) reuses the memory that simulation freed, and a vehicle's turn across oncoming traffic
then goes one way or the other by run: the same seed and actions diverged from the 2nd to 4th episode.
An allocator that never reuses memory makes every restart give the fresh-process result, one that
fills new memory with junk changes nothing, and one that hands out addresses in falling order flips
the results: SUMO orders something by address.

So no simulation ever runs twice in one process. This host imports libsumo and numpy, never starts SUMO,
and does nothing between forks; each episode process it forks starts with the same memory, so episode k
runs the same whatever ran before it, in this process tree or in another. Once the host has sent one
byte saying it is ready, the env sends it one byte with the episode's socket attached (SCM_RIGHTS); the
forked child reads the request from that socket and serves the episode on it
(tasks/traffic/protocol.py); the host closes its copy and goes back to waiting. When the env side
closes the control socket, the host reaps its children and exits, so their CPU time counts in the
process tree that started it. The host dies with the process that started it (parent-death signal),
and each episode process with the host.
"""

from __future__ import annotations

import ctypes
import os
import signal
import socket
import sys
import traceback
from multiprocessing.connection import Connection
from pathlib import Path

PR_SET_PDEATHSIG = 1
THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
"""Set to 1 for the host, so that numpy starts no thread pool: the host must be one thread to fork."""


def _die_with_parent() -> None:
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


def _threads() -> int:
    return len(os.listdir("/proc/self/task"))


def _failure(exc: Exception, what: str):
    from tasks.errors import TaskError
    from tasks.traffic.protocol import Failed

    if isinstance(exc, TaskError):  # ours: already a sentence
        return Failed(message=str(exc))
    return Failed(message=f"SUMO {what}: {exc} (SUMO's own error, if any, is on stderr)")


def serve(conn: Connection) -> None:
    """The episode process: one request, then its episode, on `conn`."""
    from tasks.traffic import protocol as p
    from tasks.traffic.live import LiveEpisode, run_fixed_time

    request, _ = p.receive(conn, p.Request)
    try:
        if not request.control:
            run_fixed_time(request.network, request.seed, Path(request.tripinfo))
            p.send(conn, p.Finished())
            return
        episode = LiveEpisode(request.network, request.seed, Path(request.tripinfo))
    except Exception as exc:
        p.send(conn, _failure(exc, "could not run the episode"))
        return
    obs, states = episode.observe([0] * len(episode.intersections))
    p.send(conn, p.Started(intersections=episode.facts()), obs, states)
    while True:
        try:
            command, _ = p.receive(conn, p.Command)
        except EOFError:  # the env closed the episode before its end
            episode.close()
            return
        try:
            if isinstance(command, p.Draw):
                scene, frame = episode.draw(command.every)
                p.send(conn, p.Drawn(scene=scene, frame=frame))
                continue
            obs, states, done = episode.step(command.actions)
        except Exception as exc:
            episode.close()
            p.send(conn, _failure(exc, "failed during the episode"))
            return
        phases = [x.current for x in episode.intersections]
        p.send(conn, p.Stepped(done=done, phases=phases, frames=episode.take_frames()), obs, states)
        if done:
            return


def _fork_episode(fd: int, children: set[int]) -> None:
    from tasks.traffic import protocol as p

    if _threads() != 1:
        with Connection(fd) as conn:
            p.send(
                conn, p.Failed(message=f"the traffic host runs {_threads()} threads and cannot fork safely")
            )
        return
    pid = os.fork()
    if pid == 0:
        _die_with_parent()
        status = 0
        try:
            with Connection(fd) as conn:
                serve(conn)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the env closed its end mid-step (it ended the episode, or its process ended)
        except Exception:
            traceback.print_exc()
            status = 1
        finally:
            sys.stderr.flush()
            os._exit(status)
    os.close(fd)
    children.add(pid)


def _reap(children: set[int], block: bool) -> None:
    for pid in list(children):
        done, _ = os.waitpid(pid, 0 if block else os.WNOHANG)
        if done:
            children.discard(pid)


def main() -> None:
    _die_with_parent()
    control = socket.socket(fileno=int(sys.argv[1]))
    # Everything an episode needs is imported here, before any fork: each child starts from this memory.
    import numpy  # noqa: F401

    import tasks.traffic.live
    import tasks.traffic.protocol

    tasks.traffic.live._libsumo()
    control.sendall(b"R")  # ready: the env's first request waits for this byte
    children: set[int] = set()
    while True:
        message, fds, _, _ = socket.recv_fds(control, 1, 1)
        if not message:
            break
        _reap(children, block=False)
        for fd in fds:
            _fork_episode(fd, children)
    _reap(children, block=True)


if __name__ == "__main__":
    main()
