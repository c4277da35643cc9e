"""The SUMO rollout in the recording: lanes, vehicles and signals of a trained policy, read back.

One candidate trains on the tiny generated network through `arbo evaluate` (the user's path: learner,
reward worker, clean scorer), and the checks read its `.rrd` and compare it with SUMO itself.
"""

from __future__ import annotations

import itertools
import json
import subprocess

import numpy as np
import pytest

import tasks
from tasks.traffic.rollout import LIGHT_COLOURS, speed_colours
from tests.rerun_read import entities, series, view_classes
from tests.test_rerun_search import ARBO

pytestmark = pytest.mark.sumo

ROOT = "/candidates/reference_reward.py"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[dict, dict, list[str]]:
    out = tmp_path_factory.mktemp("traffic-rollout") / "one.rrd"
    reward = tasks.reference_reward_file(tasks.make("traffic-tiny"))
    done = subprocess.run(
        [*ARBO, "evaluate", str(reward), "--task", "traffic-tiny", "--profile", "quick",
         "--recording", str(out), "--json"],
        capture_output=True, text=True, timeout=300, check=True,
    )  # fmt: skip
    return json.loads(done.stdout), entities(out), view_classes(out)


def _lane_strips(rows) -> list[np.ndarray]:
    (strips,) = rows[f"static:{ROOT}/rollout/network/lanes"]["LineStrips2D:strips"]
    return [np.asarray(s, dtype=float) for s in strips]


def _distance_to_lanes(points: np.ndarray, strips: list[np.ndarray]) -> np.ndarray:
    """Each point's distance to the nearest lane segment."""
    best = np.full(len(points), np.inf)
    for strip in strips:
        for a, b in itertools.pairwise(strip):
            ab = b - a
            t = np.clip(((points - a) @ ab) / max(ab @ ab, 1e-12), 0.0, 1.0)
            best = np.minimum(best, np.linalg.norm(points - (a + t[:, None] * ab), axis=1))
    return best


def test_the_rollout_has_vehicle_positions_on_the_lanes_every_simulated_second(recorded):
    result, rows, _ = recorded
    assert result["error"] is None
    vehicles = rows[f"{ROOT}/rollout/vehicles"]
    frames = vehicles["Points2D:positions"]
    times = sorted(vehicles["sim_time"])
    # The tiny network's 600 s, one frame a second, the start included.
    assert len(frames) == 601
    assert times[0] == 0
    assert times[-1] == 600 * 10**9
    counts = [len(f or []) for f in frames]
    assert max(counts) >= 5, "the tiny network's demand should put several vehicles on the map at once"
    points = np.array([p for f in frames for p in (f or [])], dtype=float)
    # Vehicles drive on lanes (or inside junctions, between lane ends): never far from a lane.
    assert np.percentile(_distance_to_lanes(points, _lane_strips(rows)), 99) < 10.0
    colours = {_rgba(c) for f in vehicles["Points2D:colors"] for c in (f or [])}
    # The speed scale runs red -> yellow -> green: one of red and green is always full, never blue.
    assert all((r == 255 or g == 255) and b == 0 and a == 255 for r, g, b, a in colours)
    assert len(colours) > 3, "vehicles at several speeds should get several colours"
    assert {tuple(c) for c in speed_colours(np.array([0.0, 30.0])).tolist()} == {
        (255, 0, 0, 255),
        (0, 255, 0, 255),
    }


def _rgba(packed: int) -> tuple[int, ...]:
    """Rerun stores a colour as one 0xRRGGBBAA integer."""
    return tuple((int(packed) >> s) & 255 for s in (24, 16, 8, 0))


def test_each_signal_shows_its_links_in_light_colours_and_the_chosen_phase_per_control_step(recorded):
    _, rows, _ = recorded
    lights = {tuple(c) for c in LIGHT_COLOURS.values()}
    signals = sorted(k for k in rows if k.startswith(f"{ROOT}/rollout/signals/") and k.count("/") == 5)
    assert [s.rsplit("/", 1)[1] for s in signals] == ["A0", "B0"]  # the tiny network's two signals
    for signal in signals:
        frames = rows[signal]["Points2D:colors"]
        assert len(frames) == 601
        assert all(_rgba(c) in lights for f in frames for c in f)
        phases = series(rows[f"{signal}/phase"], "rollout_step", "Scalars:scalars")
        assert [t for t, _ in phases] == list(range(61))  # reset + 60 control steps
        assert all(float(p).is_integer() and 0 <= p < 4 for _, p in phases)
    (strips,) = rows[f"static:{ROOT}/rollout/network/lanes"]["LineStrips2D:strips"]
    assert len(strips) > 8


def test_the_metric_curve_of_a_traffic_task_is_its_training_episodes(recorded):
    result, rows, _ = recorded
    curve = series(rows[f"{ROOT}/train/negative_delay"], "timesteps", "Scalars:scalars")
    assert [t for t, _ in curve] == result["series"]["negative_delay"]["timesteps"]
    assert [v for _, v in curve] == pytest.approx(result["series"]["negative_delay"]["values"])
    (about,) = rows[f"static:{ROOT}/rollout/about"]["TextDocument:text"]
    assert about == [
        f"The policy at the end of training ({result['timesteps']:,} timesteps), greedy, held-out seed 1000000."
    ]


def test_the_default_layout_shows_a_traffic_rollout_as_a_map(recorded):
    *_, views = recorded
    assert "2D" in views
    assert "3D" not in views
