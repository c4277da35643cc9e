"""The reward worker: the only process that ever runs a candidate's code.

Run by path (`python -I reward_worker.py`), never imported: it loads the standard library, numpy and
the candidate file, and nothing else of ours. The learner starts it inside the sandbox (sandbox.py)
and speaks a small binary protocol over the worker's stdin and stdout:

  learner -> worker   u32 length + JSON init message (oracle/messages.py, WorkerInit), then one frame
                      per batch: u32 rows + the float64 state-and-action rows, (state fields..., action)
                      each. A batch holds whole vectorised steps (rows = steps x n_envs, step-major): one
                      step, or a whole rollout's steps when the learner defers rewards to its end.
  worker -> learner   u8 kind + u32 length + payload. kind 0 (ready, or the first result): u32 length
                      + JSON term names, then float64 rows x (total, terms...); kind 2 (every later
                      result): the floats alone, the names being the same; kind 1 (failure): JSON with
                      the failure's kind, message, the candidate's traceback and the row it failed on
                      (messages.WorkerFailure).
  shared counter      an 8-byte memory the learner maps too: the rows of the current batch done so far,
                      so that a timeout names the state that hung.

The output rules repeat those of tasks/contract.py, since this file may import nothing of ours.
"""

import json
import linecache
import math
import mmap
import numbers
import os
import re
import struct
import sys
import traceback

OK, FAILURE, VALUES = 0, 1, 2
TERM_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")  # matched whole: fullmatch
MAX_TERMS = 32
# Modules loaded before privileges are dropped: the interpreter's own files may be unreadable to the
# unprivileged user afterwards (a Python under /root, say), so a reward can import these and numpy only.
# Loading them costs about 0.1 s; the sandbox, not this list, is what confines the code.
PRELOADED = (  # noqa: SIM905 - a word list reads better than a 60-item literal
    "math cmath random statistics functools itertools collections collections.abc typing dataclasses "
    "operator heapq bisect decimal fractions numbers string textwrap re json copy enum types warnings "
    "weakref abc contextlib traceback time datetime struct array io os sys glob fnmatch pathlib shutil "
    "tempfile pickle inspect ast hashlib base64 secrets uuid queue select errno stat platform signal "
    "socket subprocess threading ctypes importlib importlib.util logging resource encodings.idna "
    "numpy numpy.linalg numpy.random numpy.fft"
).split()


class Failure(Exception):
    def __init__(self, kind, message, tb="", row=None):
        super().__init__(message)
        self.kind, self.message, self.tb, self.row = kind, message, tb, row


def read_exact(fd, n, buf=None):
    buf = bytearray(n) if buf is None else buf
    view, got = memoryview(buf), 0
    while got < n:
        k = os.readv(fd, [view[got:]])
        if not k:
            raise EOFError
        got += k
    return buf


def send(fd, kind, payload):
    data = struct.pack("<BI", kind, len(payload)) + payload
    while data:
        data = data[os.write(fd, data) :]


def candidate_traceback(exc, filename):
    frames = [f for f in traceback.extract_tb(exc.__traceback__) if f.filename != __file__]
    lines = ["Traceback (most recent call last):\n", *traceback.format_list(frames)]
    lines += traceback.format_exception_only(type(exc), exc)
    return "".join(lines)


def classify(exc, filename, where):
    kind = "memory" if isinstance(exc, MemoryError) else "exception"
    message = f"{type(exc).__name__} {where}: {exc}" if str(exc) else f"{type(exc).__name__} {where}"
    return Failure(kind, message, candidate_traceback(exc, filename))


def real(value, what):
    if type(value) is float:  # the common case, checked first: this runs on every step
        return value
    if hasattr(value, "shape") and getattr(value, "size", 0) == 1 and hasattr(value, "reshape"):
        value = value.reshape(()).item()
    if isinstance(value, bool) or type(value).__name__ == "bool_" or not isinstance(value, numbers.Real):
        raise Failure("contract", f"{what} must be a real number, got {type(value).__name__}")
    return float(value)


def check_names(terms):
    if len(terms) > MAX_TERMS:
        raise Failure("contract", f"at most {MAX_TERMS} terms, got {len(terms)}")
    for name in terms:
        if not isinstance(name, str) or not TERM_NAME.fullmatch(name):
            raise Failure("contract", f"term name {name!r} must be an identifier of at most 64 characters")
    return list(terms)


def check_output(value, names, expected):
    """(total, [term values in the order of names], names, expected) from compute_reward's return
    value. names and expected (the same names, as a set) are None on the first call, when the term
    names are checked and fixed. This runs for every state: the common case is checked first."""
    if type(value) is not tuple or len(value) != 2:
        raise Failure("contract", "compute_reward must return a tuple (total, terms)")
    total, terms = value
    if type(total) is not float:
        total = real(total, "the total reward")
    if not isinstance(terms, dict):
        raise Failure("contract", f"terms must be a dict of name -> float, got {type(terms).__name__}")
    if names is None:
        names = check_names(terms)
        expected = frozenset(names)
    elif terms.keys() != expected:
        raise Failure(
            "contract",
            f"compute_reward returned terms {sorted(map(str, terms))} after {sorted(names)}: "
            "the term names must be the same on every call",
        )
    values = []
    for name in names:
        term = terms[name]
        values.append(term if type(term) is float else real(term, f"term {name!r}"))
    return total, values, names, expected


def drop_privileges(init):
    for name in PRELOADED:
        __import__(name)
    if init.get("uid") is not None and os.getuid() == 0:
        os.setgroups([])
        os.setgid(init["gid"])
        os.setuid(init["uid"])
    os.chdir(init["workdir"])


def load(code, filename):
    lines = code.splitlines(keepends=True)
    linecache.cache[filename] = (len(code), None, lines, filename)
    try:
        compiled = compile(code, filename, "exec")
    except SyntaxError as exc:
        where = f"line {exc.lineno}" if exc.lineno else "unknown line"
        raise Failure(
            "syntax", f"{exc.msg} ({filename}, {where})", "".join(traceback.format_exception_only(exc))
        ) from None
    namespace = {"__name__": "candidate_reward", "__file__": filename}
    try:
        exec(compiled, namespace)
    except BaseException as exc:
        raise classify(exc, filename, "while loading the file") from None
    fn = namespace.get("compute_reward")
    if not callable(fn):
        raise Failure("contract", "the file defines no function compute_reward(state, action)")
    import inspect

    try:
        inspect.signature(fn).bind(None, None)
    except TypeError:
        raise Failure(
            "contract", "compute_reward must accept two positional arguments: (state, action)"
        ) from None
    except ValueError:
        pass
    return fn


def serve(fn, init, inp, out, done):
    """Answer batches until the learner closes the pipe; `done[0]` counts the rows of this batch done."""
    import numpy as np

    layout, offset = [], 0
    for name, size, shape in init["fields"]:
        # A 1-d field's slice has its shape already; others (scalars: shape ()) need a reshape.
        layout.append((name, offset, offset + size, None if shape == [size] else tuple(shape)))
        offset += size
    action_shape = tuple(init["action_shape"])
    action_reshape = None if action_shape == (math.prod(action_shape),) else action_shape
    row = offset + math.prod(action_shape)
    names = expected = None
    first = True
    while True:
        head = os.read(inp, 4)
        if len(head) < 4:
            if not head:
                return
            head += bytes(read_exact(inp, 4 - len(head)))
        (n,) = struct.unpack("<I", head)
        # A fresh read-only array each batch (it lives on the immutable bytes just read): a reward that
        # keeps a reference sees its own copy, and cannot write to it.
        data = bytes(read_exact(inp, 8 * n * row))
        rows = np.frombuffer(data, dtype=np.float64).reshape(n, row)
        # One view per field over the whole batch; a state's field is then one index into it (a scalar
        # field indexed with `...`, so that it stays a 0-d array).
        columns = []
        for name, lo, hi, shape in layout:
            if shape is None:
                columns.append((name, rows[:, lo:hi], False))
            else:
                columns.append((name, rows[:, lo:hi].reshape((n, *shape)), shape == ()))
        actions = (
            rows[:, offset:] if action_reshape is None else rows[:, offset:].reshape((n, *action_reshape))
        )
        action_scalar = action_shape == ()
        flat = []
        for i in range(n):
            done[0] = i
            state = {name: column[i, ...] if scalar else column[i] for name, column, scalar in columns}
            try:
                value = fn(state, actions[i, ...] if action_scalar else actions[i])
                total, values, names, expected = check_output(value, names, expected)
            except Failure as failure:
                failure.row = i
                raise
            except BaseException as exc:
                failure = classify(exc, init["filename"], "in compute_reward")
                failure.row = i
                raise failure from None
            flat.append(total)
            flat += values
        done[0] = n
        body = struct.pack(f"<{len(flat)}d", *flat)
        if first:
            names_json = json.dumps(names).encode()
            send(out, OK, struct.pack("<I", len(names_json)) + names_json + body)
            first = False
        else:
            send(out, VALUES, body)


def stand_in_for_init():
    """In a fresh PID namespace this process is init, which ignores its own signals and must reap
    orphans. Fork the real worker below it; init waits, then exits with the worker's status (128 + the
    signal's number when a signal killed it), and the kernel kills what is left in the namespace."""
    if os.getpid() != 1:
        return
    worker = os.fork()
    if worker == 0:
        return
    for fd in (0, 1):
        os.close(fd)
    while True:
        try:
            pid, status = os.wait()
        except ChildProcessError:
            os._exit(70)
        if pid == worker:
            code = os.waitstatus_to_exitcode(status)
            os._exit(128 - code if code < 0 else code)


def report(out, failure):
    payload = {"kind": failure.kind, "message": failure.message, "traceback": failure.tb, "row": failure.row}
    send(out, FAILURE, json.dumps(payload).encode())


def main():
    stand_in_for_init()
    inp, out = os.dup(0), os.dup(1)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.dup2(2, 1)  # the candidate's prints go to the log, never into the protocol
    filename = "reward.py"
    try:
        (length,) = struct.unpack("<I", read_exact(inp, 4))
        init = json.loads(read_exact(inp, length))
        filename = init["filename"]
        done = memoryview(mmap.mmap(init["progress_fd"], 8)).cast("q")
        os.close(init["progress_fd"])
        drop_privileges(init)
        fn = load(init["code"], filename)
        send(out, OK, b"ready")
        serve(fn, init, inp, out, done)
    except Failure as failure:
        report(out, failure)
    except EOFError:
        pass
    except BaseException as exc:
        report(out, classify(exc, filename, "in the reward worker"))
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


if __name__ == "__main__":
    main()
