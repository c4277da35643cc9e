"""Ant velocity tracking: a four-legged robot follows a commanded planar velocity and yaw rate. Read-only.

The world is gymnasium's MuJoCo `Ant-v5` with its reward removed; the environment returns 0 and your
reward function alone decides what the policy is paid for. Two tasks share this file:
- `ant_flat`: Ant-v5's own flat floor;
- `ant_rough`: the floor replaced by a heightfield (tasks/ant/terrain.py): a 0.25 m grid of heights
  drawn uniformly from {0, 0.02, 0.04, 0.06, 0.08} m with numpy.random.default_rng(5), linear in
  between, covering x, y in [-30, 30] m. The policy is blind to it (it sees no height map).

The policy commands joint angles, not torques, as Isaac Lab's legged robots do: Ant-v5's eight motors
are replaced by position servos (tasks/ant/model.py). Each servo applies
    torque = SERVO_KP * (target - angle) - SERVO_KV * angular velocity,  clipped to +-TORQUE_LIMIT,
at every 0.01 s physics step, where the target is the action mapped linearly from [-1, 1] onto the
joint's range (action 0 is the middle of the range: hips straight, ankles at 50 degrees). The torque
limit is Ant-v5's motor gear, so the servos are no stronger than the motors they replace.

Each episode draws one command and keeps it for the whole episode: forward speed vx, sideways speed vy
(both in the heading frame: x along the torso's heading projected on the ground, y to its left, z up)
and yaw rate wz (counter-clockwise seen from above), each uniform in COMMAND_LOW..COMMAND_HIGH. An
episode reset with seed s draws its command from numpy.random.default_rng(s); an unseeded reset draws
the next command from the generator of the last seeded one.

Episodes last EPISODE_STEPS = 400 steps of 0.05 s (20 s; frame skip 5 of a 0.01 s MuJoCo step). An
episode ends early when the ant falls: Ant-v5's own health check, the torso's height z (world frame,
metres above z = 0) leaving [0.2, 1.0] (falling flat, flipping over, or jumping). Resets follow Ant-v5:
every position (the torso's included, so it starts within 0.1 m of the origin) gets uniform noise in
[-0.1, 0.1], every velocity Gaussian noise of standard deviation 0.1.

The policy observes Ant-v5's 27 values (torso height and orientation quaternion, 8 joint angles, torso
linear velocity in the world frame and angular velocity in the body frame, 8 joint velocities) followed
by the command [vx, vy, wz] and the measured [vx, vy, wz] of the last step (heading frame, as in
base_lin_vel[:2] and base_yaw_rate below; at reset, the velocities after the reset noise). Your reward
reads the named state below.

The acceptance metric (computed by the oracle, in a process your code never runs in) is at the end of
this file: tracking_score = -(mean over held-out episodes of: the mean per-step tracking error over
the steps the ant lived + the fall charge). Per step, the tracking error is
    |(vx, vy) - (cmd vx, cmd vy)|  (Euclidean, m/s)  +  YAW_LEVER * |wz - cmd wz|  (m/s),
capped at ERROR_CAP; the fall charge bills the command's speed |(cmd vx, cmd vy)| + YAW_LEVER*|cmd wz|
(the error of standing still) for every step a fall removed from the episode, as a share of
EPISODE_STEPS. 0 is perfect tracking; standing still for the whole episode scores minus the
command's speed.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import gymnasium as gym
import numpy as np

from tasks.spec import StateField
from tasks.state import STATE_KEY, offsets, vector_size

EPISODE_STEPS = 400
STEP_SECONDS = 0.05
COMMAND_LOW = np.array([0.0, -0.5, -0.5])
"""Lower end of the command [vx (m/s), vy (m/s), wz (rad/s)]."""
COMMAND_HIGH = np.array([1.0, 0.5, 0.5])
"""Upper end of the command [vx (m/s), vy (m/s), wz (rad/s)]."""
YAW_LEVER = 0.5
"""Metres: a yaw-rate error of 1 rad/s counts as a speed error of 0.5 m/s, the speed it gives a point
0.5 m from the torso's centre (about where the ant's knees are)."""
ERROR_CAP = 5.0
"""m/s: a per-step error above this counts as this, so one physics blow-up cannot swamp the mean."""
MAX_COMMAND_SPEED = float(np.hypot(1.0, 0.5) + YAW_LEVER * 0.5)
METRIC_RANGE = (-(ERROR_CAP + MAX_COMMAND_SPEED), 0.0)
HEALTHY_Z = (0.2, 1.0)
SERVO_KP = 200.0
"""Servo stiffness, torque units per rad."""
SERVO_KV = 10.0
"""Servo damping, torque units per rad/s."""
TORQUE_LIMIT = 150.0
"""Largest servo torque, in MuJoCo torque units (Ant-v5's motors: ctrl 1 x gear 150)."""

STATE_FIELDS = (
    StateField(
        name="command_lin_vel",
        shape=(2,),
        frame="heading frame [forward, left]",
        unit="m/s",
        description="The commanded planar velocity [vx, vy]; fixed for the whole episode.",
    ),
    StateField(
        name="command_yaw_rate",
        shape=(),
        frame="about world z (counter-clockwise from above)",
        unit="rad/s",
        description="The commanded yaw rate wz; fixed for the whole episode.",
    ),
    StateField(
        name="base_lin_vel",
        shape=(3,),
        frame="heading frame [forward, left, up] at the end of the step",
        unit="m/s",
        description="Torso velocity over the step: (position after - position before) / 0.05 s.",
    ),
    StateField(
        name="base_yaw_rate",
        shape=(),
        frame="about world z (counter-clockwise from above)",
        unit="rad/s",
        description="Change of the torso's heading over the step (wrapped to (-pi, pi]) / 0.05 s.",
    ),
    StateField(
        name="base_ang_vel",
        shape=(3,),
        frame="torso body frame [x, y, z]",
        unit="rad/s",
        description="Torso angular velocity after the step (roll and pitch rates are x and y).",
    ),
    StateField(
        name="projected_gravity",
        shape=(3,),
        frame="torso body frame [x, y, z]",
        unit="1 (unit vector)",
        description="Direction of gravity seen from the torso: [0, 0, -1] when level and upright.",
    ),
    StateField(
        name="base_pos",
        shape=(3,),
        frame="world [x, y, z] (episode starts at x = y = 0)",
        unit="m",
        description="Torso centre after the step; z is the height the fall check reads.",
    ),
    StateField(
        name="ground_height",
        shape=(),
        frame="world z",
        unit="m",
        description="Height of the ground directly under the torso centre (always 0 on flat ground).",
    ),
    StateField(
        name="joint_pos",
        shape=(8,),
        frame="joint space [hip_1, ankle_1, hip_2, ankle_2, hip_3, ankle_3, hip_4, ankle_4]",
        unit="rad",
        description="Joint angles after the step; hips within +-30 deg, ankles 30..70 deg in magnitude.",
    ),
    StateField(
        name="joint_vel",
        shape=(8,),
        frame="joint space, same order as joint_pos",
        unit="rad/s",
        description="Joint angular velocities after the step.",
    ),
    StateField(
        name="joint_torque",
        shape=(8,),
        frame="joint space, same order as joint_pos",
        unit="MuJoCo torque units (at most TORQUE_LIMIT = 150 in magnitude)",
        description="Torque the servos applied at the last physics step of the action; Ant-v5's "
        "control cost is 0.5 * sum((joint_torque / 150)^2).",
    ),
    StateField(
        name="foot_contact_force",
        shape=(4,),
        frame="legs [front left, front right, back left, back right]",
        unit="N",
        description="Magnitude of the external (contact) force on each lower leg after the step.",
    ),
    StateField(
        name="prev_action",
        shape=(8,),
        frame="actuator space, same order as the action",
        unit="1 (normalised joint target)",
        description="The action of the previous step; zeros at the first step of an episode.",
    ),
    StateField(
        name="fell",
        shape=(),
        frame="n/a",
        unit="1",
        description="1 if this step ends the episode by a fall (torso z outside [0.2, 1.0]), else 0.",
    ),
    StateField(
        name="step",
        shape=(),
        frame="n/a",
        unit="steps",
        description="Steps taken in this episode including this one: 1 at the first step.",
    ),
    StateField(
        name="episode_steps",
        shape=(),
        frame="n/a",
        unit="steps",
        description="Length of an episode that does not fall (400).",
    ),
)

ACTION_DOC = (
    "action: shape (8,), the target angles of the servos [hip_4, ankle_4, hip_1, ankle_1, hip_2, "
    "ankle_2, hip_3, ankle_3], each in [-1, 1] mapped linearly onto its joint's range, -1 its low end "
    "and 1 its high end (hips -30..30 deg, ankles 1 and 4 30..70 deg, ankles 2 and 3 -70..-30 deg); "
    "out-of-range actions are clipped before the step. Legs 1..4 are front left, front right, back "
    "left, back right."
)

_SIZE = vector_size(STATE_FIELDS, (8,))
_AT = offsets(STATE_FIELDS)
_FEET = ("left_ankle_geom", "right_ankle_geom", "third_ankle_geom", "fourth_ankle_geom")


def _heading(quat: np.ndarray) -> float:
    w, x, y, z = quat
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def _to_heading(vx: float, vy: float, heading: float) -> tuple[float, float]:
    c, s = np.cos(heading), np.sin(heading)
    return c * vx + s * vy, -s * vx + c * vy


class RewardlessAnt(gym.Wrapper):
    """Ant-v5 on the servo model that returns reward 0, takes actions in [-1, 1] as joint targets,
    samples a command per episode, appends it (and the measured planar velocity) to the observation and
    writes the state of STATE_FIELDS, packed with the action, into info["arbo_state"] straight from
    MuJoCo's data."""

    def __init__(self, env: gym.Env, heights: np.ndarray | None):
        super().__init__(env)
        base = env.unwrapped
        self._model, self._data = base.model, base.data
        self._heights = heights
        self._feet = [base.model.geom(name).bodyid[0] for name in _FEET]
        self._rng: np.random.Generator | None = None
        self.command = np.zeros(3)
        self._step = 0
        self._prev_action = np.zeros(8)
        self._pos = np.zeros(3)
        self._yaw = 0.0
        # The servos' target ranges are the joints' ranges (the model's ctrlrange, in radians).
        self._target_low, self._target_high = base.model.actuator_ctrlrange.T.copy()
        self.action_space = gym.spaces.Box(-1.0, 1.0, (8,), np.float32)
        low = np.concatenate([env.observation_space.low, np.full(6, -np.inf)])
        self.observation_space = gym.spaces.Box(low, -low, dtype=np.float64)

    def _ground(self, x: float, y: float) -> float:
        if self._heights is None:
            return 0.0
        from tasks.ant.terrain import height_at

        return height_at(self._heights, x, y)

    def reset(self, *, seed=None, options=None):
        obs, _ = self.env.reset(seed=seed, options=options)
        if seed is not None or self._rng is None:
            self._rng = np.random.default_rng(seed)
        self.command = self._rng.uniform(COMMAND_LOW, COMMAND_HIGH)
        if options and "command" in options:
            self.command = np.asarray(options["command"], dtype=np.float64).copy()
        data = self._data
        self._step, self._prev_action = 0, np.zeros(8)
        self._pos, self._yaw = data.qpos[:3].copy(), _heading(data.qpos[3:7])
        vx, vy = _to_heading(data.qvel[0], data.qvel[1], self._yaw)
        return np.concatenate([obs, self.command, [vx, vy, data.qvel[5]]]), {}

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        target = self._target_low + (action + 1.0) / 2.0 * (self._target_high - self._target_low)
        obs, _, terminated, truncated, _ = self.env.step(target)
        data, at = self._data, _AT
        self._step += 1
        yaw = _heading(data.qpos[3:7])
        delta = (data.qpos[:3] - self._pos) / STEP_SECONDS
        vx, vy = _to_heading(delta[0], delta[1], yaw)
        yaw_rate = (np.angle(np.exp(1j * (yaw - self._yaw)))) / STEP_SECONDS
        vector = np.empty(_SIZE)
        vector[at["command_lin_vel"]] = self.command[:2]
        vector[at["command_yaw_rate"]] = self.command[2]
        vector[at["base_lin_vel"]] = (vx, vy, delta[2])
        vector[at["base_yaw_rate"]] = yaw_rate
        vector[at["base_ang_vel"]] = data.qvel[3:6]
        # xmat is the torso's rotation (body to world); gravity in the body frame is its transpose's -z.
        vector[at["projected_gravity"]] = -data.xmat[1].reshape(3, 3)[2]
        vector[at["base_pos"]] = data.qpos[:3]
        vector[at["ground_height"]] = self._ground(data.qpos[0], data.qpos[1])
        vector[at["joint_pos"]] = data.qpos[7:15]
        vector[at["joint_vel"]] = data.qvel[6:14]
        vector[at["joint_torque"]] = data.qfrc_actuator[6:14]
        vector[at["foot_contact_force"]] = np.linalg.norm(data.cfrc_ext[self._feet, 3:], axis=1)
        vector[at["prev_action"]] = self._prev_action
        vector[at["fell"]] = float(terminated)
        vector[at["step"]] = self._step
        vector[at["episode_steps"]] = EPISODE_STEPS
        vector[_SIZE - 8 :] = action
        self._pos, self._yaw, self._prev_action = data.qpos[:3].copy(), yaw, action
        obs = np.concatenate([obs, self.command, [vx, vy, yaw_rate]])
        return obs, 0.0, terminated, truncated, {STATE_KEY: vector}


def make_env(terrain: str = "flat") -> gym.Env:
    """The rewardless servo ant on `terrain` ("flat" or "rough")."""
    from tasks.ant.model import model_file

    xml = model_file(terrain, SERVO_KP, SERVO_KV, TORQUE_LIMIT)
    kwargs = {"xml_file": xml, "include_cfrc_ext_in_observation": False, "max_episode_steps": EPISODE_STEPS}
    heights = None
    if terrain == "rough":
        from tasks.ant.terrain import terrain_heights

        heights = terrain_heights()
    return RewardlessAnt(gym.make("Ant-v5", **kwargs), heights)


def tracking_error(vector: np.ndarray) -> float:
    """One step's tracking error in m/s, from the packed state of that step (capped at ERROR_CAP)."""
    planar = np.hypot(*(vector[_AT["base_lin_vel"]][:2] - vector[_AT["command_lin_vel"]]))
    yaw = abs(vector[_AT["base_yaw_rate"]] - vector[_AT["command_yaw_rate"]])
    return float(min(planar + YAW_LEVER * yaw, ERROR_CAP))


def command_speed(command: np.ndarray) -> float:
    """The command's speed in m/s: the tracking error of standing still."""
    return float(np.hypot(command[0], command[1]) + YAW_LEVER * abs(command[2]))


def episode_error(errors: Sequence[float], speed: float, episode_steps: int = EPISODE_STEPS) -> float:
    """Mean error over the steps lived plus the fall charge: `speed` for each of the episode_steps -
    len(errors) steps a fall removed, as a share of episode_steps."""
    lived = len(errors)
    return float(np.mean(errors)) + speed * (episode_steps - lived) / episode_steps


def tracking_score(
    policy: Callable[[np.ndarray], np.ndarray], seeds: Sequence[int], terrain: str = "flat"
) -> float:
    """The acceptance metric: minus the mean episode_error over held-out episodes (one per seed).

    All episodes run in lock-step so the policy sees one batch of observations per step; the policy is
    deterministic (the oracle passes the mean action). A fallen episode stops stepping.
    """
    envs = [make_env(terrain) for _ in seeds]
    obs = np.stack([env.reset(seed=int(seed))[0] for env, seed in zip(envs, seeds, strict=True)])
    errors: list[list[float]] = [[] for _ in envs]
    alive = [True] * len(envs)
    for _ in range(EPISODE_STEPS):
        actions = policy(obs)
        for i, env in enumerate(envs):
            if not alive[i]:
                continue
            obs[i], _, terminated, truncated, info = env.step(actions[i])
            errors[i].append(tracking_error(info[STATE_KEY]))
            alive[i] = not (terminated or truncated)
        if not any(alive):
            break
    scores = [episode_error(e, command_speed(env.command)) for e, env in zip(errors, envs, strict=True)]
    for env in envs:
        env.close()
    return -float(np.mean(scores))
