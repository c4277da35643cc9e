"""The recording when things go wrong: a failing candidate, a viewer that is not there, a SIGKILL,
and no recording at all (`--no-rerun`)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from tests.conftest import ROOT, processes_with
from tests.rerun_read import chunks, entities, series
from tests.test_rerun_search import ARBO, free_port, wait_for

pytestmark = pytest.mark.mujoco

RAISES = """\
import numpy as np


def compute_reward(state, action):
    if state["step"] > 3:
        raise ZeroDivisionError("the reward gave up at step four")
    return 0.0, {"zero": 0.0}
"""


def test_a_failed_candidate_has_its_traceback_and_a_viewer_that_is_not_there_costs_nothing(tmp_path: Path):
    reward = tmp_path / "gives_up.py"
    reward.write_text(RAISES)
    out = tmp_path / "one.rrd"
    dead = f"connect=rerun+http://127.0.0.1:{free_port()}/proxy"  # nothing listens there
    started = time.monotonic()
    done = subprocess.run(
        [*ARBO, "evaluate", str(reward), "--task", "reacher", "--profile", "quick", "--recording", str(out), "--rerun", dead],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=180,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "failed (exception)" in done.stdout
    assert "no viewer at" in done.stderr
    (text,) = entities(out)["/candidates/gives_up.py/train/error"]["TextLog:text"]
    assert text[0].startswith("exception: ZeroDivisionError")
    assert 'File "gives_up.py", line 6, in compute_reward' in text[0]
    assert time.monotonic() - started < 120


def test_a_learner_sigkilled_mid_training_leaves_its_curves_so_far_and_the_failure_in_the_recording(
    tmp_path: Path,
):
    out = tmp_path / "killed.rrd"
    evaluation = subprocess.Popen(
        [*ARBO, "evaluate", str(ROOT / "tasks" / "reacher" / "reference_reward.py"), "--task", "reacher",
         "--timesteps", "8192", "--profile", "quick", "--recording", str(out), "--json"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    try:
        # The first training segment is written at the first checkpoint (4,096 of 8,192 timesteps).
        scratch = Path(tempfile.gettempdir())
        wait_for(
            lambda: any(scratch.glob("arbo-rerun-*/segments/*reference_reward.py.learner*.rrd")),
            240,
            "the learner's first segment",
            evaluation,
            every=0.002,  # the kill must land in the other half of training, however fast the machine
        )
        (learner,) = [p for p in processes_with("oracle.learner") if _parent(p) == evaluation.pid]
        os.kill(learner, signal.SIGKILL)
        stdout, _ = evaluation.communicate(timeout=120)
    finally:
        if evaluation.poll() is None:
            evaluation.kill()
    result = json.loads(stdout)
    assert result["error"]["kind"] == "killed"
    rows = entities(out)
    logged = series(rows["/candidates/reference_reward.py/train/gpt_reward"], "timesteps", "Scalars:scalars")
    assert logged
    assert logged[-1][0] < 8192
    assert rows["/candidates/reference_reward.py/train/error"]["TextLog:text"][0][0].startswith("killed")


def _parent(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


def test_no_rerun_writes_nothing_and_the_run_still_works(tmp_path: Path):
    done = subprocess.run(
        [*ARBO, "run", "--task", "reacher", "--profile", "quick", "--budget", "2", "--max-attempts", "2",
         "--agent", "command:true", "--runs-dir", str(tmp_path), "--run-id", "quiet", "--no-rerun"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    run = tmp_path / "quiet"
    assert len((run / "host" / "observations.jsonl").read_text().splitlines()) == 2
    assert not (run / "recording.rrd").exists()
    assert not (run / "host" / "rerun").exists()
    assert list(tmp_path.rglob("*.rrd")) == []


def test_conflicting_rerun_options_are_refused_with_what_is_allowed(tmp_path: Path):
    done = subprocess.run(
        [*ARBO, "run", "--task", "reacher", "--budget", "1", "--runs-dir", str(tmp_path), "--rerun", "watch"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2
    assert "connect=URL, serve or serve=HOST:PORT" in done.stderr
    assert not any(tmp_path.iterdir())


@pytest.mark.slow  # a whole search and its resume: ~45 s of CPU
def test_a_host_sigkilled_mid_training_leaves_a_readable_recording_and_resume_completes_it(tmp_path: Path):
    run = tmp_path / "crash"
    host = subprocess.Popen(
        [*ARBO, "run", "--task", "reacher", "--agent", "scripted", "--profile", "quick", "--budget", "3",
         "--n-max", "2", "--runs-dir", str(tmp_path), "--run-id", "crash"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    segments = run / "host" / "rerun"
    try:
        # Round 2's learner has written a segment and is still training or scoring.
        wait_for(lambda: (run / "recording.rrd").exists(), 300, "round 1's recording", host)
        wait_for(
            lambda: any(segments.glob("*candidates+2+*learner*.rrd")), 300, "round 2's first segment", host
        )
        assert processes_with("oracle.learner") or processes_with("oracle.scorer")
    finally:
        os.killpg(host.pid, signal.SIGKILL)
        host.wait()
    lines = (run / "host" / "observations.jsonl").read_text().splitlines()
    assert len(lines) == 1, "the kill landed in round 2"
    paths = {c.entity_path for c in chunks(run / "recording.rrd")}
    assert "/candidates/1/reward1.py/train/gpt_reward" in paths
    assert not any(p.startswith("/candidates/2/") for p in paths)
    for segment in segments.glob("*.rrd"):
        assert chunks(segment), segment  # whole files only, the killed learner's included

    wait_for(lambda: not processes_with(str(run)), 30, "the killed run's processes to go")
    done = subprocess.run(
        [*ARBO, "run", "--resume", str(run)], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    rows = entities(run / "recording.rrd")
    lines = [json.loads(x) for x in (run / "host" / "observations.jsonl").read_text().splitlines()]
    assert [r for r, _ in series(rows["/search/rounds"], "round", "TextLog:text")] == [1, 2]
    for line in lines:
        for candidate in line["raw"]["candidates"]:
            name = Path(candidate["file"]).name
            for key, curve in candidate["series"].items():
                logged = series(
                    rows[f"/candidates/{line['round']}/{name}/train/{key}"], "timesteps", "Scalars:scalars"
                )
                # Each point once: the cut-short attempt's segments were dropped, not folded in beside the retrain.
                assert [t for t, _ in logged] == curve["timesteps"]
    assert not list(segments.glob("*.rrd"))
