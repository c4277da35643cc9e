"""One held-out episode of a scored policy, logged to Rerun from the clean scorer.

Any MuJoCo task gets its world drawn from the model itself: each body an entity posed at every step
(`data.xpos`, `data.xquat`), each visible geom a static shape under its body (boxes, capsules,
spheres, ellipsoids, cylinders, planes, heightfields and meshes). A task adds markers (target, goal,
commanded velocity) or replaces the logger (tasks/rollout.py says how).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from oracle.recording import Segments, entity
from tasks.rollout import Marker, RolloutLogger

HIDDEN_GROUPS = 3
"""Geoms in groups >= 3 are hidden by MuJoCo's own viewer by default (collision-only geoms, usually)."""
UNBOUNDED_PLANE = 5.0
"""Half-size in metres drawn for a plane MuJoCo declares infinite (size 0)."""


def _xyzw(wxyz: np.ndarray) -> np.ndarray:
    return np.asarray(wxyz)[..., [1, 2, 3, 0]]


def _rgba(color: np.ndarray) -> list[int]:
    return [round(255 * float(c)) for c in np.clip(color, 0.0, 1.0)]


def _name(kind: str, model: Any, index: int, obj: int) -> str:
    import mujoco

    return mujoco.mj_id2name(model, obj, index) or f"{kind}{index}"


class MujocoRolloutLogger:
    """Bodies posed per step and geoms from the model; `markers(env)` adds a task's own extras."""

    def __init__(self, markers: Callable[[Any], Any] | None = None):
        self._markers = markers
        self._positions: list[np.ndarray] = []
        self._quaternions: list[np.ndarray] = []
        self._times: list[float] = []
        self._marks: dict[str, list[tuple[int, Marker]]] = {}
        self._static: list[tuple[str, tuple[Any, ...]]] = []
        self._bodies: list[str] = []

    def begin(self, env: Any) -> None:
        import mujoco
        import rerun as rr

        model = env.unwrapped.model
        body = mujoco.mjtObj.mjOBJ_BODY
        self._bodies = [entity("bodies", _name("body", model, b, body)) for b in range(model.nbody)]
        self._static = [("", (rr.ViewCoordinates.RIGHT_HAND_Z_UP,))]
        for g in range(model.ngeom):
            if model.geom_group[g] >= HIDDEN_GROUPS:
                continue
            shape = _geom_shape(model, g)
            if shape is None:
                continue
            rgba = model.mat_rgba[model.geom_matid[g]] if model.geom_matid[g] >= 0 else model.geom_rgba[g]
            if rgba[3] <= 0:
                continue
            place = rr.Transform3D(translation=model.geom_pos[g], quaternion=_xyzw(model.geom_quat[g]))
            name = _name("geom", model, g, mujoco.mjtObj.mjOBJ_GEOM)
            path = f"{self._bodies[model.geom_bodyid[g]]}/{entity(name)}"
            self._static.append((path, (place, shape(_rgba(rgba)))))

    def record(self, env: Any) -> None:
        data = env.unwrapped.data
        self._positions.append(data.xpos.copy())
        self._quaternions.append(data.xquat.copy())
        self._times.append(float(data.time))
        if self._markers is not None:
            step = len(self._times) - 1
            for marker in self._markers(env):
                self._marks.setdefault(marker.name, []).append((step, marker))

    def send(self, sink: Any) -> None:
        import rerun as rr

        for path, archetypes in self._static:
            sink.log(path, *archetypes, static=True)
        steps = np.arange(len(self._times))
        times = np.asarray(self._times) - self._times[0]
        index = [rr.TimeColumn("rollout_step", sequence=steps), rr.TimeColumn("sim_time", duration=times)]
        positions, quaternions = np.stack(self._positions), _xyzw(np.stack(self._quaternions))
        for b, path in enumerate(self._bodies):
            sink.send_columns(
                path, index, rr.Transform3D.columns(translation=positions[:, b], quaternion=quaternions[:, b])
            )
        for name, marks in self._marks.items():
            at = [s for s, _ in marks]
            where = [
                rr.TimeColumn("rollout_step", sequence=at),
                rr.TimeColumn("sim_time", duration=times[at]),
            ]
            origins = np.array([m.position for _, m in marks], dtype=float)
            colors = [m.color for _, m in marks]
            if marks[0][1].vector is not None:
                vectors = np.array([m.vector for _, m in marks], dtype=float)
                columns = rr.Arrows3D.columns(origins=origins, vectors=vectors, colors=colors)
            else:
                radii = [m.radius for _, m in marks]
                columns = rr.Points3D.columns(positions=origins, radii=radii, colors=colors)
            sink.send_columns(entity("markers", name), where, columns)


def _geom_shape(model: Any, g: int) -> Callable[[list[int]], Any] | None:
    """A factory colour -> Rerun archetype drawing geom `g` in its own frame, or None for a kind skipped."""
    import mujoco
    import rerun as rr

    kind, size = mujoco.mjtGeom(model.geom_type[g]), model.geom_size[g]
    t = mujoco.mjtGeom
    if kind == t.mjGEOM_BOX:
        return lambda c: rr.Boxes3D(half_sizes=[size], colors=[c], fill_mode="solid")
    if kind == t.mjGEOM_SPHERE:
        return lambda c: rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], colors=[c], fill_mode="solid")
    if kind == t.mjGEOM_ELLIPSOID:
        return lambda c: rr.Ellipsoids3D(half_sizes=[size], colors=[c], fill_mode="solid")
    if kind == t.mjGEOM_CAPSULE:
        # MuJoCo's capsule is centred on its frame; Rerun's runs from the origin along +z.
        return lambda c: rr.Capsules3D(
            lengths=[2 * size[1]], radii=[size[0]], translations=[[0, 0, -size[1]]], colors=[c]
        )
    if kind == t.mjGEOM_CYLINDER:
        return lambda c: rr.Cylinders3D(lengths=[2 * size[1]], radii=[size[0]], colors=[c], fill_mode="solid")
    if kind == t.mjGEOM_PLANE:
        half = [s if s > 0 else UNBOUNDED_PLANE for s in size[:2]]
        return lambda c: rr.Boxes3D(half_sizes=[[*half, 0.0]], colors=[c], fill_mode="solid")
    if kind == t.mjGEOM_HFIELD:
        vertices, triangles = _heightfield(model, model.geom_dataid[g])
        return lambda c: rr.Mesh3D(vertex_positions=vertices, triangle_indices=triangles, albedo_factor=c)
    if kind == t.mjGEOM_MESH:
        m = model.geom_dataid[g]
        start, count = model.mesh_vertadr[m], model.mesh_vertnum[m]
        faces = model.mesh_face[model.mesh_faceadr[m] : model.mesh_faceadr[m] + model.mesh_facenum[m]]
        vertices = model.mesh_vert[start : start + count]
        return lambda c: rr.Mesh3D(vertex_positions=vertices, triangle_indices=faces, albedo_factor=c)
    return None


def _heightfield(model: Any, h: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles of heightfield `h`: nrow x ncol samples over [-x, x] x [-y, y], z to top."""
    rows, cols = int(model.hfield_nrow[h]), int(model.hfield_ncol[h])
    sx, sy, top, _ = model.hfield_size[h]
    start = model.hfield_adr[h]
    z = model.hfield_data[start : start + rows * cols].reshape(rows, cols) * top
    ys, xs = np.meshgrid(np.linspace(-sy, sy, rows), np.linspace(-sx, sx, cols), indexing="ij")
    vertices = np.stack([xs, ys, z], axis=-1).reshape(-1, 3)
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols - 1), indexing="ij")
    a = (r * cols + c).ravel()
    triangles = np.concatenate(
        [np.stack([a, a + 1, a + cols + 1], 1), np.stack([a, a + cols + 1, a + cols], 1)]
    )
    return vertices, triangles


def rollout_logger(task: Any, env: Any) -> RolloutLogger | None:
    """The task's own logger, else the MuJoCo one when the env is a MuJoCo env, else None."""
    custom = getattr(task, "rollout_logger", None)
    if custom is not None:
        return custom()
    base = env.unwrapped
    if hasattr(base, "model") and hasattr(base, "data") and type(base.model).__name__ == "MjModel":
        return MujocoRolloutLogger(getattr(task, "rollout_markers", None))
    return None


def log_rollout(task: Any, policy: Callable[[np.ndarray], np.ndarray], seed: int, segments: Segments) -> int:
    """Play one episode of `policy` from reset(seed) and log it under `rollout`; returns the steps played."""
    import rerun as rr

    env = task.make_env()
    try:
        logger = rollout_logger(task, env)
        obs, _ = env.reset(seed=seed)
        if logger is None:
            segments.log("rollout", rr.TextDocument("This task has no rollout logger."), static=True)
            return 0
        logger.begin(env)
        logger.record(env)
        act = getattr(task, "rollout_action", None) or (lambda policy, obs: policy(obs[None])[0])
        steps, done = 0, False
        while not done:
            obs, _, terminated, truncated, _ = env.step(act(policy, obs))
            logger.record(env)
            steps, done = steps + 1, terminated or truncated
        logger.send(_Under(segments, "rollout"))
        return steps
    finally:
        env.close()


class _Under:
    """A RecordingSink that puts every entity under `prefix`."""

    def __init__(self, segments: Segments, prefix: str):
        self._segments, self._prefix = segments, prefix

    def send_columns(self, path: str, indexes: Any, columns: Any) -> None:
        self._segments.send_columns(f"{self._prefix}/{path}" if path else self._prefix, indexes, columns)

    def log(self, path: str, *archetypes: Any, static: bool = False) -> None:
        self._segments.log(f"{self._prefix}/{path}" if path else self._prefix, *archetypes, static=static)


def record_scoring(
    task: Any,
    spec: Any,
    values: dict[int, float],
    policy: Callable[[np.ndarray], np.ndarray],
    about: str,
    seed: int,
) -> None:
    """The metric at each scored point under `train/<key>`, then one held-out episode of `policy`."""
    import rerun as rr

    from oracle.recording import RecordingSpec

    segments = Segments(RecordingSpec.from_json(spec), "scorer")
    steps = sorted(values)
    segments.send_columns(
        entity("train", task.spec.metric.key),
        [rr.TimeColumn("timesteps", sequence=steps)],
        rr.Scalars.columns(scalars=[values[t] for t in steps]),
    )
    segments.log("rollout/about", rr.TextDocument(about), static=True)
    segments.flush()
    log_rollout(task, policy, seed, segments)
    segments.close()
