"""A real search's Rerun recording, read back: curves, the search timeline, rollouts, a live viewer.

One `arbo run` (scripted proposer, Reacher's quick profile) streams to a real Rerun gRPC server
(`rerun --serve-grpc`, the viewer's proxy) that is stopped in the middle of the run.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

import tasks
from tests.conftest import ROOT
from tests.rerun_read import chunks, entities, series, view_classes

pytestmark = [pytest.mark.mujoco, pytest.mark.e2e]

ARBO = [sys.executable, "-m", "arbo_mcp.cli"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(
    condition, seconds: float, what: str, proc: subprocess.Popen | None = None, every: float = 0.1
) -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        if proc is not None:
            assert proc.poll() is None, f"the process ended while waiting for {what}"
        time.sleep(every)


def listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.fixture(scope="module")
def search(tmp_path_factory) -> dict:
    """A whole search streamed live to a viewer's proxy that goes away after the first round."""
    base = tmp_path_factory.mktemp("rerun")
    port = free_port()
    live = base / "live.rrd"
    viewer = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rerun",
            "--serve-grpc",
            "--bind",
            "127.0.0.1",
            "--port",
            str(port),
            "--save",
            str(live),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        # `python -m rerun` runs the viewer binary as its child, which outlives a SIGTERM to the wrapper:
        # a group of their own, killed whole at the end, leaves nothing running.
        start_new_session=True,
    )
    try:
        wait_for(lambda: listening(port), 30, "the Rerun server", viewer)
        run = base / "runs" / "search"
        host = subprocess.Popen(
            [
                *ARBO, "run", "--task", "reacher", "--agent", "scripted", "--profile", "quick",
                "--budget", "3", "--n-max", "2", "--runs-dir", str(base / "runs"), "--run-id", "search",
                "--rerun", f"connect=rerun+http://127.0.0.1:{port}/proxy",
            ],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        # The first fold writes recording.rrd after round 1; round 2 trains after it.
        wait_for(lambda: (run / "recording.rrd").exists(), 300, "the first round's recording", host)
        viewer_gone_mid_run = host.poll() is None
        viewer.send_signal(signal.SIGTERM)
        viewer.wait(timeout=30)
        _, stderr = host.communicate(timeout=300)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(viewer.pid, signal.SIGKILL)
        viewer.wait()
    assert host.returncode == 0, stderr
    lines = [json.loads(x) for x in (run / "host" / "observations.jsonl").read_text().splitlines()]
    return {
        "run": run,
        "lines": lines,
        "rows": entities(run / "recording.rrd"),
        "live": live,
        "viewer_gone_mid_run": viewer_gone_mid_run,
    }


def candidate_path(line: dict, candidate: dict) -> str:
    return f"/candidates/{line['round']}/{Path(candidate['file']).name}"


def test_each_candidates_curves_equal_its_observation_series(search):
    rows, compared = search["rows"], 0
    for line in search["lines"]:
        for candidate in line["raw"]["candidates"]:
            assert candidate["series"], "a trained candidate has series"
            for name, curve in candidate["series"].items():
                logged = series(
                    rows[f"{candidate_path(line, candidate)}/train/{name}"], "timesteps", "Scalars:scalars"
                )
                assert [t for t, _ in logged] == curve["timesteps"], name
                assert [v for _, v in logged] == pytest.approx(curve["values"], rel=1e-12), name
                compared += 1
    assert compared >= 3 * 4  # three candidates: gpt_reward, two terms, the metric


def test_the_search_timeline_matches_the_observation_lines(search):
    rows, lines = search["rows"], search["lines"]
    rounds = rows["/search/rounds"]
    assert rounds["round"] == [o["round"] for o in lines]
    assert rounds["samples"] == [o["samples_used"] for o in lines]
    for text, o in zip(rounds["TextLog:text"], lines, strict=True):
        assert text[0].startswith(f"round {o['round']}: {o['mode']}, {o['decision']}")
    scored = [(o["samples_used"], o["reward"]) for o in lines if o["reward"] is not None]
    assert series(rows["/search/round_score"], "samples", "Scalars:scalars") == scored
    best, expected = None, []
    for o in lines:
        if o["decision"] == "accepted":
            best = o["reward"]
        if best is not None:
            expected.append((o["round"], best))
    assert expected, "the search found an incumbent"
    assert series(rows["/search/best_so_far"], "round", "Scalars:scalars") == expected
    accepted = [o for o in lines if o["decision"] == "accepted"]
    incumbent = series(rows["/search/incumbent"], "round", "TextDocument:text")
    assert [r for r, _ in incumbent] == [o["round"] for o in accepted]
    assert accepted[-1]["commit"][:12] in incumbent[-1][1]


def test_every_scored_candidate_has_a_rollout_with_a_pose_per_body_per_step(search):
    model = tasks.make("reacher").make_env().unwrapped.model
    bodies = [model.body(b).name for b in range(model.nbody)]
    rows = search["rows"]
    for line in search["lines"]:
        for candidate in line["raw"]["candidates"]:
            rollout = f"{candidate_path(line, candidate)}/rollout"
            for body in bodies:
                pose = rows[f"{rollout}/bodies/{body}"]
                assert sorted(pose["rollout_step"]) == list(range(51)), body  # reset + 50 steps
                assert len(pose["Transform3D:translation"]) == len(pose["Transform3D:quaternion"]) == 51
            assert rows[f"static:{rollout}/bodies/body0/link0"]["Capsules3D:radii"]
            assert rows[f"static:{rollout}/bodies/target/target"]["Ellipsoids3D:half_sizes"]
            assert len(rows[f"{rollout}/markers/success_zone"]["Points3D:positions"]) == 51


def test_the_recording_has_one_recording_of_the_run_and_a_default_layout(search):
    import rerun.chunk as rc

    from tests.rerun_read import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = rc.RrdReader(search["run"] / "recording.rrd")
        (recording,) = reader.recordings()
        assert (recording.application_id, recording.recording_id) == ("arbo", "search")
        assert reader.blueprints()
    assert "3D" in view_classes(search["run"] / "recording.rrd")  # the Reacher's world
    assert not list((search["run"] / "host" / "rerun").glob("*.rrd")), "every segment was folded in"


def test_a_viewer_that_goes_away_mid_run_does_not_stop_the_search_and_got_the_start_live(search):
    assert search["viewer_gone_mid_run"]
    assert search["lines"][-1]["samples_used"] == 3
    live = {c.entity_path for c in chunks(search["live"])}
    first = search["lines"][0]["raw"]["candidates"][0]
    assert f"{candidate_path(search['lines'][0], first)}/train/gpt_reward" in live
    assert any(path.startswith("/search") for path in live)
