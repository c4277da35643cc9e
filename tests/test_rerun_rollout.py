"""The MuJoCo rollout logger on real models: every geom kind drawn, every body posed at every step."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

import tasks
from oracle.recording import RecordingSpec, Segments
from oracle.rollout import MujocoRolloutLogger, log_rollout
from tasks.rollout import Marker, RolloutLogger
from tests.rerun_read import entities

pytestmark = pytest.mark.mujoco

EVERY_GEOM = """
<mujoco>
  <asset>
    <hfield name="bumps" nrow="3" ncol="4" size="1 1 0.2 0.1"
            elevation="0 1 0 1  1 0 1 0  0 0 1 1"/>
    <mesh name="tetra" vertex="0 0 0  1 0 0  0 1 0  0 0 1"/>
  </asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1"/>
    <geom name="terrain" type="hfield" hfield="bumps" pos="3 0 0"/>
    <geom name="hidden" type="box" size="0.1 0.1 0.1" pos="5 5 0" group="3"/>
    <body name="bob" pos="0 0 1">
      <freejoint/>
      <geom name="cube" type="box" size="0.1 0.2 0.3"/>
      <geom name="pill" type="capsule" size="0.05 0.2" pos="0.3 0 0"/>
      <geom name="ball" type="sphere" size="0.1" pos="0 0.3 0"/>
      <geom name="egg" type="ellipsoid" size="0.1 0.2 0.3" pos="0 0 0.4"/>
      <geom name="can" type="cylinder" size="0.1 0.2" pos="-0.3 0 0"/>
      <geom name="shard" type="mesh" mesh="tetra" pos="0 -0.3 0"/>
    </body>
  </worldbody>
</mujoco>
"""


class _Unwrapped:
    """What the logger reads of a gymnasium MuJoCo env: `.unwrapped.model` and `.unwrapped.data`."""

    def __init__(self, xml: str):
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self.unwrapped = self


def _segments(tmp_path: Path) -> Segments:
    return Segments(RecordingSpec("test", str(tmp_path), "candidates/1/reward1.py"), "scorer")


def _file(tmp_path: Path) -> Path:
    (only,) = tmp_path.glob("*.rrd")
    return only


def test_every_geom_kind_is_drawn_and_the_falling_body_is_posed_at_each_step(tmp_path: Path):
    env = _Unwrapped(EVERY_GEOM)
    logger = MujocoRolloutLogger(lambda e: [Marker("up", e.data.xpos[1].tolist(), vector=[0, 0, 1])])
    assert isinstance(logger, RolloutLogger)
    logger.begin(env)
    mujoco.mj_forward(env.model, env.data)
    heights = []
    for _ in range(20):
        logger.record(env)
        heights.append(env.data.xpos[1, 2])
        mujoco.mj_step(env.model, env.data)
    segments = _segments(tmp_path)
    logger.send(segments)
    segments.close()
    rows = entities(_file(tmp_path))
    root = "/candidates/1/reward1.py"
    drawn = {
        "world/floor": "Boxes3D:half_sizes",
        "world/terrain": "Mesh3D:triangle_indices",
        "bob/cube": "Boxes3D:half_sizes",
        "bob/pill": "Capsules3D:lengths",
        "bob/ball": "Ellipsoids3D:half_sizes",
        "bob/egg": "Ellipsoids3D:half_sizes",
        "bob/can": "Cylinders3D:lengths",
        "bob/shard": "Mesh3D:vertex_positions",
    }
    for geom, component in drawn.items():
        assert rows[f"static:{root}/bodies/{geom}"][component], geom
    assert f"static:{root}/bodies/world/hidden" not in rows
    assert len(rows[f"static:{root}/bodies/world/terrain"]["Mesh3D:triangle_indices"][0]) == 2 * 2 * 3
    assert rows[f"static:{root}/bodies/bob/pill"]["Capsules3D:lengths"] == [[pytest.approx(0.4)]]
    bob = rows[f"{root}/bodies/bob"]
    assert bob["rollout_step"] == list(range(20))
    z = [t[0][2] for t in bob["Transform3D:translation"]]
    assert z == pytest.approx(heights, abs=1e-6)
    assert z[-1] < z[0]  # it falls
    assert len(rows[f"{root}/markers/up"]["Arrows3D:vectors"]) == 20


def test_a_reacher_rollout_poses_each_body_as_the_simulation_did(tmp_path: Path):
    task = tasks.make("reacher")
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(50, 2))
    played = iter(actions)
    segments = _segments(tmp_path)
    assert log_rollout(task, lambda obs: next(played)[None], 7, segments) == 50
    segments.close()
    env = task.make_env()
    env.reset(seed=7)
    expected = [env.unwrapped.data.xpos.copy()]
    for action in actions:
        env.step(action)
        expected.append(env.unwrapped.data.xpos.copy())
    rows = entities(_file(tmp_path))
    model = env.unwrapped.model
    for b in range(model.nbody):
        pose = rows[f"/candidates/1/reward1.py/rollout/bodies/{model.body(b).name}"]
        assert pose["rollout_step"] == list(range(51))
        assert np.array([t[0] for t in pose["Transform3D:translation"]]) == pytest.approx(
            np.array(expected)[:, b], abs=1e-6
        )


@pytest.mark.parametrize("task_id", ["ant_flat", "walker_track"])
def test_a_velocity_tracking_rollout_draws_the_command_and_the_measured_velocity_as_arrows(
    task_id, tmp_path: Path
):
    task = tasks.make(task_id)
    env = task.make_env()
    env.reset(seed=1_000_000)
    command = np.atleast_1d(env.command).copy()
    rng = np.random.default_rng(1)
    segments = _segments(tmp_path)
    steps = log_rollout(
        task, lambda obs: rng.uniform(-0.3, 0.3, (1, *env.action_space.shape)), 1_000_000, segments
    )
    segments.close()
    rows = entities(_file(tmp_path))
    markers = "/candidates/1/reward1.py/rollout/markers"
    arrows = np.array([v[0] for v in rows[f"{markers}/command"]["Arrows3D:vectors"]])
    assert len(arrows) == steps + 1  # after reset and after every step
    # The commanded planar speed, whatever the heading the arrow is turned to.
    assert np.linalg.norm(arrows[:, :2], axis=1) == pytest.approx(
        np.hypot(*command[:2]) if len(command) > 1 else command[0], abs=1e-6
    )
    measured = np.array([v[0] for v in rows[f"{markers}/velocity"]["Arrows3D:vectors"]])
    assert len(measured) == steps + 1
    assert np.abs(measured).max() > 0.01  # the body moved under random actions
