"""A process's share of a run's Rerun recording: complete .rrd segments, written atomically.

Every process of a run logs into one recording (application id `arbo`, recording id = the run id):
the host (the search, and each candidate's training curves, from the learner's events: the learner
itself never imports Rerun, whose threads would share its pinned CPU) and each scorer (the metric and
the rollout). No process appends to the run's `recording.rrd`: each writes what it logged, batch by
batch, as small segment files (each a whole .rrd with its footer, renamed into place), and the host
folds the segments into `recording.rrd`. A process killed at any point so leaves only whole files
behind: Rerun's file sink leaves a torn last message after a SIGKILL, and a torn .rrd cannot be read.

A live viewer (optional) gets the same data as it is logged, over gRPC. A viewer that is not there is
found out by a connection probe first, since the SDK blocks for seconds on a sink it cannot reach; one
that goes away later only drops data.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import socket
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from arbo_mcp.shared.atomic import write_atomic

APPLICATION_ID = "arbo"
SEGMENT_SUFFIX = ".rrd"
LIVE_EVERY = 2.0
"""Seconds between two sends of buffered training curves to a live viewer."""


@dataclass(frozen=True)
class RecordingSpec:
    """Where one candidate's processes log: passed as JSON in the learner's and the scorer's job."""

    recording_id: str
    segment_dir: str
    path: str
    """Entity path of the candidate, e.g. `candidates/3/reward1.py`."""
    live_url: str | None = None
    """A Rerun gRPC proxy (`rerun+http://127.0.0.1:9876/proxy`) to stream to as well, or None."""

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, value: dict[str, Any] | RecordingSpec | None) -> RecordingSpec | None:
        if value is None or isinstance(value, RecordingSpec):
            return value
        return cls(**value)


def entity(*parts: object) -> str:
    """An entity path from raw parts (file names may hold dots, spaces or slashes)."""
    import rerun as rr

    return "/".join(rr.escape_entity_path_part(str(p)) for p in parts)


def reachable(url: str, timeout: float = 0.5) -> bool:
    """Whether something listens at a gRPC URL's host and port."""
    parts = urlsplit(url)
    try:
        with socket.create_connection((parts.hostname or "127.0.0.1", parts.port or 9876), timeout=timeout):
            return True
    except OSError:
        return False


# The SDK never frees a RecordingStream's two threads, so a process keeps one stream per use and
# recording for its whole life instead of one per segment or per candidate.
_streams: dict[tuple[str, ...], Any] = {}
_streams_lock = threading.Lock()
_render_lock = threading.Lock()


def _stream(*key: str) -> Any:
    import rerun as rr

    with _streams_lock:
        if key not in _streams:
            _streams[key] = rr.RecordingStream(APPLICATION_ID, recording_id=key[1], send_properties=False)
        return _streams[key]


def live_stream(recording_id: str, url: str | None):
    """A stream to the viewer at `url`, or None when there is none or it cannot be reached."""
    if not url or not reachable(url):
        return None
    import rerun as rr

    key = ("live", recording_id, url)
    with _streams_lock:
        fresh = key not in _streams
    stream = _stream(*key)
    if fresh:
        stream.set_sinks(rr.GrpcSink(url))
    return stream


_blueprint_stream: Any = None


def send_blueprint(stream: Any, blueprint: Any, make_active: bool = True) -> None:
    """`rr.send_blueprint`, less its leak: it makes a new blueprint stream (two threads) on every call.

    One blueprint stream serves the process; each send logs the blueprint into a fresh memory sink of
    it. Uses the SDK's own steps (rerun 0.41: `bindings.new_blueprint`, `Blueprint._log_to_stream`);
    on another SDK without them, falls back to `rr.send_blueprint`.
    """
    global _blueprint_stream
    import rerun as rr
    import rerun_bindings as bindings

    try:
        with _streams_lock:
            if _blueprint_stream is None:
                _blueprint_stream = rr.RecordingStream._from_native(
                    bindings.new_blueprint(
                        application_id=APPLICATION_ID,
                        make_default=False,
                        make_thread_default=False,
                        default_enabled=True,
                    )
                )
            storage = _blueprint_stream.memory_recording()
            _blueprint_stream.set_time("blueprint", sequence=0)
            blueprint.to_blueprint()._log_to_stream(_blueprint_stream)
        bindings.send_blueprint(storage.storage, make_active, True, recording=stream.to_native())
    except AttributeError:
        rr.send_blueprint(blueprint, make_active=make_active, recording=stream)


def render(recording_id: str, ops: Sequence[Callable[[Any], None]]) -> bytes:
    """Replay `ops` into this process's rendering stream: the bytes of one whole .rrd."""
    with _render_lock:  # one sink at a time: a round's candidates render from threads of their own
        stream = _stream("render", recording_id)
        out = stream.binary_stream()
        for op in ops:
            op(stream)
        return out.read(flush=True) or b""


def write_segment(
    segment_dir: Path, name: str, ops: Sequence[Callable[[Any], None]], recording_id: str
) -> Path:
    """`ops` as one whole .rrd segment in `segment_dir`."""
    data = render(recording_id, ops)
    segment_dir.mkdir(parents=True, exist_ok=True)
    final = segment_dir / f"{name}{SEGMENT_SUFFIX}"
    write_atomic(final, data)
    return final


class Segments:
    """Logs under one entity path: to the live viewer at once, to a segment file at each `flush`."""

    def __init__(self, spec: RecordingSpec, role: str):
        self.spec = spec
        self._name = f"{time.time_ns():020d}.{spec.path.replace('/', '+')}.{role}.{os.getpid()}"
        self._ops: list[Callable[[Any], None]] = []
        self._count = 0
        self._live = live_stream(spec.recording_id, spec.live_url)

    def _full(self, path: str) -> str:
        return f"{self.spec.path}/{path}" if path else self.spec.path

    def _do(self, op: Callable[[Any], None]) -> None:
        self._ops.append(op)
        if self._live is not None:
            try:
                op(self._live)
            except Exception as exc:  # a viewer's trouble must never stop the training
                warnings.warn(f"rerun: live viewer dropped: {exc}", RuntimeWarning, stacklevel=2)
                self._live = None

    def send_columns(self, path: str, indexes: Sequence[Any], columns: Any) -> None:
        import rerun as rr

        full = self._full(path)
        self._do(lambda stream: rr.send_columns(full, indexes=indexes, columns=columns, recording=stream))

    def log(self, path: str, *archetypes: Any, static: bool = False) -> None:
        full = self._full(path)
        self._do(lambda stream: stream.log(full, *archetypes, static=static))

    def flush(self) -> None:
        if not self._ops:
            return
        write_segment(
            Path(self.spec.segment_dir), f"{self._name}.{self._count:04d}", self._ops, self.spec.recording_id
        )
        self._ops = []
        self._count += 1

    def close(self) -> None:
        self.flush()
        if self._live is not None:
            with contextlib.suppress(Exception):
                self._live.flush(timeout_sec=2.0)


class TrainingLog:
    """A candidate's training curves from the learner's progress events: each rollout's per-step
    means of gpt_reward and every term, vs timesteps.

    Rows are buffered and sent as one column per series: to a live viewer every LIVE_EVERY seconds,
    to a segment file at every checkpoint.
    """

    def __init__(self, spec: RecordingSpec):
        self.segments = Segments(spec, "learner")
        self._rows: dict[str, tuple[list[int], list[float]]] = {}
        self._sent = time.monotonic()
        self._broken = False

    @classmethod
    def open(cls, spec: dict[str, Any] | None) -> TrainingLog | None:
        spec = RecordingSpec.from_json(spec)
        return cls(spec) if spec is not None else None

    def add(self, timesteps: int, means: dict[str, float]) -> None:
        with self._guard():
            self._add(timesteps, means)

    def checkpoint(self) -> None:
        with self._guard():
            self._send()
            self.segments.flush()

    def close(self) -> None:
        with self._guard():
            self._send()
            self.segments.close()

    @contextlib.contextmanager
    def _guard(self) -> Iterator[None]:
        # The recording is for watching: a failure to write it (a full disk) must not fail the training.
        if self._broken:
            yield
            return
        try:
            yield
        except Exception:
            self._broken = True
            traceback.print_exc()
            print("rerun: this candidate's curves are no longer recorded", file=sys.stderr)

    def _add(self, timesteps: int, means: dict[str, float]) -> None:
        for key, value in means.items():
            steps, values = self._rows.setdefault(key, ([], []))
            steps.append(timesteps)
            values.append(value)
        if time.monotonic() - self._sent >= LIVE_EVERY:
            self._send()

    def _send(self) -> None:
        import rerun as rr

        for key, (steps, values) in self._rows.items():
            if steps:
                self.segments.send_columns(
                    entity("train", key),
                    [rr.TimeColumn("timesteps", sequence=steps)],
                    rr.Scalars.columns(scalars=values),
                )
        self._rows = {}
        self._sent = time.monotonic()


def record_failure(spec: dict[str, Any] | RecordingSpec | None, error: Any, timesteps: int) -> None:
    """The failed candidate's named failure and traceback, as an error text log under `train/error`."""
    spec = RecordingSpec.from_json(spec)
    if spec is None:
        return
    import rerun as rr

    text = f"{error.kind}: {error.message}"
    if error.traceback:
        text += f"\n\n{error.traceback}"
    segments = Segments(spec, "outcome")
    segments.send_columns(
        "train/error",
        [rr.TimeColumn("timesteps", sequence=[timesteps])],
        rr.TextLog.columns(text=[text], level=["ERROR"]),
    )
    segments.close()


def read_chunks(path: Path) -> Iterator[Any]:
    """The chunks of an .rrd file's first recording (quietly: a footerless file warns otherwise)."""
    import rerun.chunk as rc

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = rc.RrdReader(path)
        chunks = list(reader.stream()) if reader.recordings() else []
    yield from chunks
