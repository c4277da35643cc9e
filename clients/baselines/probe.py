"""Running LLM-written functions (R*'s reward modules and critics) on recorded trajectory states.

R*'s alignment needs module values and critic metrics at every recorded step. That code is hostile
input, so it never runs in the proposer's process: each batch goes to a fresh interpreter in isolated
mode (`python -I`) with an empty environment and a private temporary working directory, in a session
of its own. The child imports what the code may use (numpy and a few standard modules, `PRELOADED`),
reads its one job on stdin, and then confines itself for good (confine.py: limits on memory, CPU time
and file size; a seccomp filter that refuses every new process, program and socket; Landlock, which
refuses every file access), before the code runs. So the functions can fork nothing, send nothing,
and read, write or run no file; the host's own containment beside it is the wall clock: past
`WALL_SECONDS` the child's session is killed.

What comes back is only numbers, or a failure: the exception's type, its message cut to `MESSAGE_CHARS`
(dropped where Landlock is missing, so that no file read can be quoted), and the lines of the code it
passed through; nothing it does can reach a score (the oracle never sees it). The child's answer is read
up to `ANSWER_BYTES`, its other output discarded. A failure is raised as `errors.ProbeError`.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import selectors
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

__all__ = ["critic_metrics", "module_values"]

MEMORY_BYTES = 2 << 30
CPU_SECONDS = 120
WALL_SECONDS = 180.0
ANSWER_BYTES = 64 << 20
"""The largest answer read back (values for every recorded step)."""
MESSAGE_CHARS = 200
"""How much of a failing function's exception message comes back."""
PRELOADED = ("math", "statistics", "itertools", "functools", "collections", "operator", "random", "threading")
"""Standard modules the code may import (besides numpy): nothing is importable once confined."""
_ALSO_LOADED = ("socket", "subprocess", "signal")
"""Loaded too, so that what code does with them is refused by the kernel's filters, whatever is imported."""
_ENV = {
    "PATH": "/usr/bin:/bin",
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}


def module_values(
    code: str, layout: list[tuple[str, list[int]]], rows: list[list[float]], params: list[dict[str, Any]]
) -> list[dict[str, list[float]]]:
    """For each parameter setting: each module's (unweighted) value at each row."""
    answer = _run({"call": "modules", "code": code, "layout": layout, "rows": rows, "params": params})
    return answer["values"]


def critic_metrics(
    code: str, layout: list[tuple[str, list[int]]], rows: list[list[float]]
) -> dict[str, list[float]]:
    """Each metric of the critic at each row."""
    return _run({"call": "critic", "code": code, "layout": layout, "rows": rows})["metrics"]


def _run(job: dict[str, Any]) -> dict[str, Any]:
    # Imported here: this file is also the child's script, run isolated, where the package is not importable.
    from clients.baselines.errors import ProbeError

    with (
        tempfile.TemporaryDirectory(prefix="arbo-probe-") as scratch,
        subprocess.Popen(
            [sys.executable, "-I", str(Path(__file__).resolve()), str(MEMORY_BYTES), str(CPU_SECONDS)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            cwd=scratch,
            env={**_ENV, "HOME": scratch},
            start_new_session=True,
        ) as child,
    ):
        try:
            out, err, late = _exchange(child, json.dumps(job).encode())
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(child.pid, signal.SIGKILL)
    if late:
        raise ProbeError(f"the functions ran past {WALL_SECONDS:g} s")
    if len(out) > ANSWER_BYTES:
        raise ProbeError(f"the probe answered more than {ANSWER_BYTES >> 20} MB")
    try:
        answer = json.loads(out.strip().splitlines()[-1])
    except (IndexError, ValueError):
        said = err.decode(errors="replace").strip()[-500:]
        raise ProbeError(f"the probe died ({child.returncode}): {said}") from None
    if not isinstance(answer, dict) or not isinstance(answer.get("error", ""), str):
        raise ProbeError("the probe answered something other than values or a failure")
    if "error" in answer:
        raise ProbeError(answer["error"])
    return answer


def _exchange(child: subprocess.Popen, job: bytes) -> tuple[bytes, bytes, bool]:
    """Send the job, read the answer (up to ANSWER_BYTES + 1) and the last of stderr, within WALL_SECONDS;
    (stdout, stderr tail, whether the wall clock ran out)."""
    assert child.stdin is not None
    assert child.stdout is not None
    assert child.stderr is not None
    deadline = time.monotonic() + WALL_SECONDS
    out, err = bytearray(), bytearray()
    with selectors.DefaultSelector() as selector:
        os.set_blocking(child.stdin.fileno(), False)
        selector.register(child.stdin, selectors.EVENT_WRITE)
        selector.register(child.stdout, selectors.EVENT_READ)
        selector.register(child.stderr, selectors.EVENT_READ)
        pending = memoryview(job)
        while selector.get_map():
            left = deadline - time.monotonic()
            if left <= 0:
                return bytes(out), bytes(err), True
            for key, _ in selector.select(left):
                if key.fileobj is child.stdin:
                    try:
                        pending = pending[os.write(child.stdin.fileno(), pending[: 1 << 16]) :]
                    except BrokenPipeError:
                        pending = pending[:0]
                    if not pending:
                        selector.unregister(child.stdin)
                        child.stdin.close()
                    continue
                chunk = os.read(key.fileobj.fileno(), 1 << 16)
                if not chunk:
                    selector.unregister(key.fileobj)
                elif key.fileobj is child.stdout:
                    out += chunk
                    if len(out) > ANSWER_BYTES:
                        return bytes(out), bytes(err), False
                else:
                    err = (err + chunk)[-4096:]
    return bytes(out), bytes(err), False


def _failure(error: BaseException, landlock: int) -> str:
    # The exception's type, its message only where no file could be read (Landlock held), and the lines
    # of the model's code it passed through: nothing else of the child's state.
    import traceback  # loaded before the child is confined (see _child)

    lines = [
        f"line {frame.lineno}, in {frame.name}"
        for frame in traceback.extract_tb(error.__traceback__)
        if frame.filename == "candidate.py"
    ]
    message = str(error)[:MESSAGE_CHARS] if landlock else "(message withheld: files were readable here)"
    where = f" (at {'; '.join(lines[-3:])})" if lines else ""
    return f"{type(error).__name__}: {message}{where}"


def _child(memory: int, cpu: int) -> None:
    import importlib
    import importlib.util
    import traceback  # noqa: F401 - for _failure, which runs where nothing can be imported any more

    spec = importlib.util.spec_from_file_location("_arbo_confine", Path(__file__).with_name("confine.py"))
    confinement = sys.modules[spec.name] = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(confinement)
    import numpy as np

    for name in (*PRELOADED, *_ALSO_LOADED):
        importlib.import_module(name)
    job = json.loads(sys.stdin.buffer.read())
    answer_fd = os.dup(1)
    # The functions' own output goes nowhere: only the answer reaches the proposer.
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    try:
        held = confinement.confine(memory, cpu)
    except (confinement.ConfinementError, OSError) as error:
        _answer(answer_fd, {"error": f"the functions could not be confined here: {error}"})
        return
    try:
        answer = _evaluate(job, np)
    except BaseException as error:  # the functions' own failure, reported as text
        answer = {"error": _failure(error, held.landlock_abi)}
    _answer(answer_fd, answer)


def _evaluate(job: dict[str, Any], np) -> dict[str, Any]:
    namespace: dict[str, Any] = {"__name__": "candidate"}
    exec(compile(job["code"], "candidate.py", "exec"), namespace)

    def unpack(row: list[float]) -> tuple[dict[str, Any], Any]:
        state, at = {}, 0
        for name, shape in job["layout"]:
            size = math.prod(shape)
            part = np.asarray(row[at : at + size], dtype=np.float64).reshape(shape)
            part.setflags(write=False)
            state[name] = part
            at += size
        return state, state.pop("action")

    steps = [unpack(row) for row in job["rows"]]

    def number(value: Any, what: str) -> float:
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"{what} is not finite ({value})")
        return value

    if job["call"] == "modules":
        modules = namespace["_MODULES"]
        values = []
        for params in job["params"]:
            values.append(
                {name: [number(f(s, a, params[name]), name) for s, a in steps] for name, f in modules.items()}
            )
        return {"values": values}
    measured = [namespace["measure"](s, a) for s, a in steps]
    names = list(namespace["METRICS"])
    return {"metrics": {n: [number(m[n], n) for m in measured] for n in names}}


def _answer(fd: int, answer: dict[str, Any]) -> None:
    data = (json.dumps(answer) + "\n").encode()
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


if __name__ == "__main__":
    _child(int(sys.argv[1]), int(sys.argv[2]))
