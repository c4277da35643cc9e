"""The run's Rerun recording: `/search` from the observations, the candidates' segments folded in.

`RUN/recording.rrd` is only ever replaced whole (written beside it, then renamed), so it is readable
at every moment, a SIGKILL included. The learners and scorers write their own segments under
`RUN/host/rerun/` (oracle/recording.py); each fold reads the previous recording, drops its `/search`
(derived state: it is rebuilt from the observation log each time, so a crash cannot leave it out of
step with the log), adds the new segments, skips any chunk it already holds, and removes the
segments it folded. Nothing of the recording can stop the search: every failure here is a warning.
"""

from __future__ import annotations

import contextlib
import fcntl
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from rich.console import Console

from arbo_mcp.host.rerun_options import RerunOptions
from arbo_mcp.shared.atomic import write_atomic
from arbo_mcp.workspace import Observation

RECORDING_FILE = "recording.rrd"
SEGMENT_DIR = ("host", "rerun")

_warn = Console(stderr=True)


def recording_file(root: Path) -> Path:
    return Path(root) / RECORDING_FILE


def segment_dir(root: Path) -> Path:
    return Path(root).joinpath(*SEGMENT_DIR)


class RunRecording:
    """One run's recording. `start`, then `candidate` for each evaluation, `round_done` after each round."""

    def __init__(
        self,
        file: Path,
        segments: Path,
        recording_id: str,
        metric_key: str,
        options: RerunOptions,
        view: str = "3d",
        only: str | None = None,
    ):
        self.file = Path(file)
        self.segments = Path(segments)
        self.recording_id = recording_id
        self.metric_key = metric_key
        self.options = options
        self.view = view
        """"3d" or "2d": how the task's rollouts are drawn (tasks.rollout.view_of)."""
        self.only = only
        """The reward file of a one-candidate recording (`arbo evaluate`): the layout opens on it."""
        self.live_url: str | None = None
        self._live: Any = None

    def start(self, observations: Sequence[Observation]) -> None:
        """Open the live sink (if any), fold what a crash left behind, and replay the recording live."""
        self.segments.mkdir(parents=True, exist_ok=True)
        with _quiet("opening the live viewer"):
            self._open_live()
        self.fold(observations)
        if self._live is not None:
            with _quiet("replaying the recording to the live viewer"):
                import rerun as rr

                from oracle.recording import read_chunks, send_blueprint

                if self.file.exists():
                    rr.send_chunks(list(read_chunks(self.file)), recording=self._live)
                send_blueprint(self._live, self._blueprint(observations))

    def _open_live(self) -> None:
        from oracle.recording import APPLICATION_ID, live_stream

        if self.options.serve is not None:
            import rerun as rr

            host, port = self.options.serve
            self._live = rr.RecordingStream(
                APPLICATION_ID, recording_id=self.recording_id, send_properties=False
            )
            sink = rr.GrpcServerSink(host, port, server_memory_limit="512MiB")
            self._live.set_sinks(sink)
            self.live_url = sink.uri
            _warn.print(f"rerun: serving this run at {self.live_url} (open it with `rerun {self.live_url}`)")
        elif self.options.connect is not None:
            self._live = live_stream(self.recording_id, self.options.connect)
            if self._live is None:
                _warn.print(
                    f"[yellow]rerun: no viewer at {self.options.connect}; recording to the file only[/]"
                )
            else:
                self.live_url = self.options.connect

    @classmethod
    def for_run(
        cls, root: Path, recording_id: str, metric_key: str, options: RerunOptions, view: str = "3d"
    ) -> RunRecording:
        return cls(recording_file(root), segment_dir(root), recording_id, metric_key, options, view)

    def candidate(self, round: int | None, file: str) -> Any:
        """Where the candidate `file` of `round` logs (an oracle RecordingSpec)."""
        from oracle.recording import RecordingSpec, entity, reachable

        url = self.live_url
        if url is not None and self.options.serve is None and not reachable(url):
            url = None  # the viewer went away: children should not wait on it
        return RecordingSpec(
            recording_id=self.recording_id,
            segment_dir=str(self.segments),
            path=entity("candidates", *([] if round is None else [round]), Path(file).name),
            live_url=url,
        )

    def _blueprint(self, observations: Sequence[Observation]) -> Any:
        return _layout(observations, self.view, self.only)

    def round_done(self, observations: Sequence[Observation]) -> None:
        """Send the new round's `/search` rows live and fold the round into the file."""
        if self._live is not None:
            with _quiet("sending the round to the live viewer"):
                from oracle.recording import send_blueprint

                _send_search(self._live, observations, self.metric_key, only_last=True)
                send_blueprint(self._live, self._blueprint(observations), make_active=False)
        self.fold(observations)

    def close(self, observations: Sequence[Observation]) -> None:
        self.fold(observations)
        if self._live is not None:
            with _quiet("flushing the live viewer"):
                self._live.flush(timeout_sec=2.0)

    def fold(self, observations: Sequence[Observation]) -> None:
        with _quiet(f"writing {self.file}"):
            fold(
                self.file,
                self.segments,
                self.recording_id,
                observations,
                self.metric_key,
                self.view,
                self.only,
            )


def fold(
    file: Path,
    segments: Path,
    recording_id: str,
    observations: Sequence[Observation],
    metric_key: str,
    view: str = "3d",
    only: str | None = None,
) -> None:
    """Rewrite `file` from itself (less `/search`), the segments and `/search` from `observations`."""
    import rerun as rr

    from oracle.recording import read_chunks, render, send_blueprint

    segments.mkdir(parents=True, exist_ok=True)
    with _locked(segments / ".fold.lock"):
        folded, stale = _ready(sorted(segments.glob("*.rrd")), len(observations))
        for segment in stale:
            segment.unlink(missing_ok=True)
        seen: set[str] = set()
        keep: list[Any] = []
        for source in ([file] if file.exists() else []) + folded:
            try:
                chunks = list(read_chunks(source))
            except Exception as exc:  # kept for a look by hand, never folded, never deleted
                _warn.print(f"[yellow]rerun: cannot read {source} ({exc}); left out[/]")
                if source != file:
                    folded.remove(source)
                continue
            for c in chunks:
                if c.id not in seen and not (source == file and c.entity_path.startswith("/search")):
                    seen.add(c.id)
                    keep.append(c)
        ops = [
            lambda stream: rr.send_chunks(keep, recording=stream),
            lambda stream: _send_search(stream, observations, metric_key),
            lambda stream: send_blueprint(stream, _layout(observations, view, only)),
        ]
        write_atomic(file, render(recording_id, ops))
        for segment in folded:
            segment.unlink(missing_ok=True)


def _ready(segments: list[Path], rounds_done: int) -> tuple[list[Path], list[Path]]:
    """The segments to fold now, and those of an attempt a crash cut short (retrained since).

    A candidate's segments wait until its round's observation is in the log: a round cut short by a
    crash is evaluated again on resume, and then only its newest attempt counts (a learner's segments
    and all that came after them). One restored from the cache after the crash keeps its first ones.
    """
    groups: dict[str, list[tuple[str, str, Path]]] = {}
    for path in segments:
        stamp, _, tail = path.name.partition(".")
        slug, role, *_ = tail.rsplit(".", 4)
        groups.setdefault(slug, []).append((stamp, role, path))
    ready, stale = [], []
    for slug, items in groups.items():
        parts = slug.split("+")
        if (
            len(parts) == 3
            and parts[0] == "candidates"
            and parts[1].isdigit()
            and int(parts[1]) > rounds_done
        ):
            continue
        latest = max((stamp for stamp, role, _ in items if role == "learner"), default="")
        for stamp, _, path in items:
            (stale if stamp < latest else ready).append(path)
    return sorted(ready), stale


def _send_search(stream: Any, observations: Sequence[Observation], key: str, only_last: bool = False) -> None:
    """`/search`: best-so-far and each round's score against samples (and rounds), the round log, the
    incumbent."""
    import rerun as rr

    rows = list(search_rows(observations, key))
    if only_last:
        rows = rows[-1:]
    if not rows:
        return

    def index(subset: list[dict]) -> list[Any]:
        return [
            rr.TimeColumn("round", sequence=[r["round"] for r in subset]),
            rr.TimeColumn("samples", sequence=[r["samples"] for r in subset]),
        ]

    def send(path: str, subset: list[dict], columns: Callable[[list[dict]], Any]) -> None:
        if subset:
            rr.send_columns(path, indexes=index(subset), columns=columns(subset), recording=stream)

    send(
        "search/rounds",
        rows,
        lambda s: rr.TextLog.columns(text=[r["text"] for r in s], level=[r["level"] for r in s]),
    )
    best = [r for r in rows if r["best"] is not None]
    send("search/best_so_far", best, lambda s: rr.Scalars.columns(scalars=[r["best"] for r in s]))
    scored = [r for r in rows if r["reward"] is not None]
    send("search/round_score", scored, lambda s: rr.Scalars.columns(scalars=[r["reward"] for r in s]))
    changed = [r for r in rows if r["incumbent"] is not None]
    send(
        "search/incumbent",
        changed,
        lambda s: rr.TextDocument.columns(
            text=[r["incumbent"] for r in s], media_type=["text/markdown"] * len(s)
        ),
    )
    stream.log("search/best_so_far", rr.SeriesLines(names=["best so far"], widths=[2.0]), static=True)
    stream.log(
        "search/round_score",
        rr.SeriesPoints(names=["round's best"], markers=["circle"], marker_sizes=[4.0]),
        static=True,
    )


def search_rows(observations: Sequence[Observation], key: str) -> Iterator[dict[str, Any]]:
    """One row per observation line: what `/search` shows of it."""
    best = None
    for o in observations:
        incumbent = None
        if o.decision == "accepted":
            top = max((c for c in o.raw.candidates if c.fully_trained), key=lambda c: c.score)
            best = top.score
            incumbent = (
                f"**Incumbent** since round {o.round}: `{top.file}`, {key} **{top.score:.4f}**, "
                f"commit `{(o.commit or '')[:12]}` on `{o.branch}`."
            )
        text = f"round {o.round}: {o.mode}, {o.decision}"
        if o.reward is not None:
            text += f", {key} {o.reward:.4f}"
        text += f" (samples {o.samples_used}, attempts {o.attempts_used})"
        for c in o.raw.candidates:
            text += f"\n  {c.file}: " + (f"{c.score:.4f}" if c.ok else f"failed ({c.error.kind})")
            text += " (duplicate: not retrained)" if c.duplicate else ""
            text += f" (stopped at {c.stopped_at} by {c.stop_rule})" if c.stopped_at is not None else ""
        for e in o.events:
            text += f"\n  event {e.kind}: {e.message}"
        level = {"accepted": "INFO", "rejected": "DEBUG", "no_commit": "WARN"}[o.decision]
        yield {
            "round": o.round,
            "samples": o.samples_used,
            "best": best,
            "reward": o.reward,
            "text": text,
            "level": level,
            "incumbent": incumbent,
        }


def _layout(observations: Sequence[Observation], view: str, only: str | None) -> Any:
    if only is None:
        return blueprint(_focus(observations), view)
    from oracle.recording import entity

    return blueprint(entity("candidates", Path(only).name), view, single=True)


def _focus(observations: Sequence[Observation]) -> str | None:
    """The candidate the default layout shows: the incumbent, else the latest scored one."""
    from oracle.recording import entity

    chosen = None
    for o in observations:
        ok = [c for c in o.raw.candidates if c.ok]
        if ok and (chosen is None or o.decision == "accepted" or chosen[2] != "accepted"):
            top = max(ok, key=lambda c: c.score)
            chosen = (o.round, top.file, o.decision)
    return entity("candidates", chosen[0], Path(chosen[1]).name) if chosen else None


def blueprint(focus: str | None, view: str = "3d", single: bool = False) -> Any:
    """The default layout: the search on one tab, the focused candidate's rollout and curves on another.

    `view` "2d" draws the rollout as a map (traffic), "3d" as a world (MuJoCo). `single` (a recording
    of one candidate, no search) opens on the candidate's tab with the rollout's timeline."""
    import rerun.blueprint as rrb

    origin = f"/{focus}" if focus else "/candidates"
    rollout = f"{origin}/rollout" if focus else origin
    if view == "2d":  # a map, with the signals' chosen phases under it
        world = rrb.Vertical(
            rrb.Spatial2DView(origin=rollout, name="rollout"),
            rrb.TimeSeriesView(origin=f"{rollout}/signals", name="signal phases"),
            row_shares=[3, 1],
        )
    else:
        world = rrb.Spatial3DView(origin=rollout, name="rollout")
    return rrb.Blueprint(
        rrb.Tabs(
            rrb.Horizontal(
                rrb.TimeSeriesView(
                    origin="/search",
                    contents=["/search/best_so_far", "/search/round_score"],
                    name="score vs samples",
                ),
                rrb.Vertical(
                    rrb.TextDocumentView(origin="/search/incumbent", name="incumbent"),
                    rrb.TextLogView(origin="/search/rounds", name="rounds"),
                ),
                name="search",
            ),
            rrb.Horizontal(
                world,
                rrb.TimeSeriesView(origin=f"{origin}/train" if focus else origin, name="training curves"),
                name="candidate" if single else "incumbent" if focus else "candidates",
            ),
            active_tab=1 if single else 0,
        ),
        rrb.TimePanel(timeline="rollout_step" if single else "samples"),
        collapse_panels=False,
    )


@contextlib.contextmanager
def _quiet(what: str) -> Iterator[None]:
    # The recording is for watching the search; trouble with it must never stop the search.
    try:
        yield
    except Exception as exc:
        _warn.print(f"[yellow]rerun: failed {what}: {type(exc).__name__}: {exc}[/]")


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    with path.open("a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


@contextlib.contextmanager
def evaluation_recording(
    file: Path | None, options: RerunOptions, reward_file: str, metric_key: str, view: str = "3d"
) -> Iterator[Any]:
    """`arbo evaluate`'s one-candidate recording: yields the candidate's RecordingSpec, or None when
    nothing was asked for (no `--recording` file and no live sink)."""
    if not options.enabled or (file is None and options.connect is None and options.serve is None):
        yield None
        return
    import tempfile
    from datetime import UTC, datetime

    with tempfile.TemporaryDirectory(prefix="arbo-rerun-") as scratch:
        target = Path(file) if file is not None else Path(scratch) / RECORDING_FILE
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        recording = RunRecording(
            target,
            Path(scratch) / "segments",
            f"evaluate-{Path(reward_file).stem}-{stamp}",
            metric_key,
            options,
            view,
            only=reward_file,
        )
        recording.start([])
        yield recording.candidate(None, reward_file)
        recording.close([])
