"""Walker speed tracking: a planar two-legged robot walks forward at a commanded speed. Read-only.

The world is gymnasium's MuJoCo `Walker2d-v5` with its reward removed; the environment returns 0 and
your reward function alone decides what the policy is paid for. The walker moves in the x-z plane
(world x forward, z up); its torso slides in x and z and pitches about y; each leg has a thigh, a leg
and a foot joint.

Each episode draws one forward-speed command, uniform in [COMMAND_LOW, COMMAND_HIGH] m/s, and keeps it
for the whole episode. An episode reset with seed s draws its command from
numpy.random.default_rng(s); an unseeded reset draws the next command from the generator of the last
seeded one.

Episodes last EPISODE_STEPS = 1000 steps of 0.008 s (8 s; frame skip 4 of a 0.002 s MuJoCo step). An
episode ends early when the walker falls: Walker2d-v5's own health check, the torso's height (world z)
leaving (0.8, 2.0) m or its pitch angle leaving (-1, 1) rad. Resets follow Walker2d-v5: every position
and velocity gets uniform noise in [-0.005, 0.005] around standing upright at rest.

The policy observes Walker2d-v5's 17 values (torso height and pitch, 6 joint angles, torso x, z and
pitch velocities, 6 joint velocities, velocities clipped to +-10) followed by the command. Your reward
reads the named state below.

The acceptance metric (computed by the oracle, in a process your code never runs in) is at the end of
this file: tracking_score = -(mean over held-out episodes of: the mean per-step tracking error over
the steps the walker lived + the fall charge). Per step, the tracking error is |forward_vel -
command_speed| in m/s, capped at ERROR_CAP; the fall charge bills the commanded speed (the error of
standing still) for every step a fall removed from the episode, as a share of EPISODE_STEPS. 0 is
perfect tracking; standing still for the whole episode scores minus the commanded speed.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import gymnasium as gym
import numpy as np

from tasks.spec import StateField
from tasks.state import STATE_KEY, offsets, vector_size

EPISODE_STEPS = 1000
STEP_SECONDS = 0.008
COMMAND_LOW = 0.5
"""m/s, the slowest commanded forward speed."""
COMMAND_HIGH = 1.5
"""m/s, the fastest commanded forward speed."""
ERROR_CAP = 5.0
"""m/s: a per-step error above this counts as this, so one physics blow-up cannot swamp the mean."""
METRIC_RANGE = (-(ERROR_CAP + COMMAND_HIGH), 0.0)

STATE_FIELDS = (
    StateField(
        name="command_speed",
        shape=(),
        frame="world x (forward)",
        unit="m/s",
        description="The commanded forward speed; fixed for the whole episode.",
    ),
    StateField(
        name="forward_vel",
        shape=(),
        frame="world x (forward)",
        unit="m/s",
        description="Torso speed over the step: (x after - x before) / 0.008 s.",
    ),
    StateField(
        name="torso_height",
        shape=(),
        frame="world z",
        unit="m",
        description="Torso height after the step (1.25 standing upright); the fall check reads it.",
    ),
    StateField(
        name="torso_angle",
        shape=(),
        frame="pitch about world y (positive leans forward)",
        unit="rad",
        description="Torso pitch after the step (0 upright); the fall check reads it.",
    ),
    StateField(
        name="torso_vel",
        shape=(3,),
        frame="world [x, z, pitch]",
        unit="m/s, m/s, rad/s",
        description="Torso velocities after the step (instantaneous, not clipped).",
    ),
    StateField(
        name="joint_pos",
        shape=(6,),
        frame="joint space [thigh, leg, foot, thigh_left, leg_left, foot_left]",
        unit="rad",
        description="Joint angles after the step; thighs and legs within -150..0 deg, feet +-45 deg.",
    ),
    StateField(
        name="joint_vel",
        shape=(6,),
        frame="joint space, same order as joint_pos",
        unit="rad/s",
        description="Joint angular velocities after the step.",
    ),
    StateField(
        name="foot_contact_force",
        shape=(2,),
        frame="feet [right, left]",
        unit="N",
        description="Magnitude of the external (contact) force on each foot after the step.",
    ),
    StateField(
        name="prev_action",
        shape=(6,),
        frame="actuator space, same order as the action",
        unit="1 (normalised torque)",
        description="The action of the previous step; zeros at the first step of an episode.",
    ),
    StateField(
        name="fell",
        shape=(),
        frame="n/a",
        unit="1",
        description="1 if this step ends the episode by a fall (height or pitch out of range), else 0.",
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
        description="Length of an episode that does not fall (1000).",
    ),
)

ACTION_DOC = (
    "action: shape (6,), the normalised torque of the motors [thigh, leg, foot, thigh_left, leg_left, "
    "foot_left] in [-1, 1] (gear 100); out-of-range actions are clipped before the step."
)

_SIZE = vector_size(STATE_FIELDS, (6,))
_AT = offsets(STATE_FIELDS)


class RewardlessWalker(gym.Wrapper):
    """Walker2d-v5 that returns reward 0, samples a speed command per episode, appends it to the
    observation and writes the state of STATE_FIELDS, packed with the action, into info["arbo_state"]."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.unwrapped
        self._data = base.data
        self._feet = [base.model.body(name).id for name in ("foot", "foot_left")]
        self._rng: np.random.Generator | None = None
        self.command = 0.0
        self._step = 0
        self._prev_action = np.zeros(6)
        self._x = 0.0
        low = np.concatenate([env.observation_space.low, [-np.inf]])
        self.observation_space = gym.spaces.Box(low, -low, dtype=np.float64)

    def reset(self, *, seed=None, options=None):
        obs, _ = self.env.reset(seed=seed, options=options)
        if seed is not None or self._rng is None:
            self._rng = np.random.default_rng(seed)
        self.command = float(self._rng.uniform(COMMAND_LOW, COMMAND_HIGH))
        if options and "command" in options:
            self.command = float(options["command"])
        self._step, self._prev_action, self._x = 0, np.zeros(6), float(self._data.qpos[0])
        return np.append(obs, self.command), {}

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        obs, _, terminated, truncated, _ = self.env.step(action)
        data, at = self._data, _AT
        self._step += 1
        vector = np.empty(_SIZE)
        vector[at["command_speed"]] = self.command
        vector[at["forward_vel"]] = (data.qpos[0] - self._x) / STEP_SECONDS
        vector[at["torso_height"]] = data.qpos[1]
        vector[at["torso_angle"]] = data.qpos[2]
        vector[at["torso_vel"]] = data.qvel[:3]
        vector[at["joint_pos"]] = data.qpos[3:9]
        vector[at["joint_vel"]] = data.qvel[3:9]
        vector[at["foot_contact_force"]] = np.linalg.norm(data.cfrc_ext[self._feet, 3:], axis=1)
        vector[at["prev_action"]] = self._prev_action
        vector[at["fell"]] = float(terminated)
        vector[at["step"]] = self._step
        vector[at["episode_steps"]] = EPISODE_STEPS
        vector[_SIZE - 6 :] = action
        self._x, self._prev_action = float(data.qpos[0]), action
        return np.append(obs, self.command), 0.0, terminated, truncated, {STATE_KEY: vector}


def make_env() -> gym.Env:
    return RewardlessWalker(gym.make("Walker2d-v5", max_episode_steps=EPISODE_STEPS))


def tracking_error(vector: np.ndarray) -> float:
    """One step's tracking error in m/s, from the packed state of that step (capped at ERROR_CAP)."""
    return float(min(abs(vector[_AT["forward_vel"]] - vector[_AT["command_speed"]]), ERROR_CAP))


def episode_error(errors: Sequence[float], speed: float, episode_steps: int = EPISODE_STEPS) -> float:
    """Mean error over the steps lived plus the fall charge: `speed` for each of the episode_steps -
    len(errors) steps a fall removed, as a share of episode_steps."""
    lived = len(errors)
    return float(np.mean(errors)) + speed * (episode_steps - lived) / episode_steps


def tracking_score(policy: Callable[[np.ndarray], np.ndarray], seeds: Sequence[int]) -> float:
    """The acceptance metric: minus the mean episode_error over held-out episodes (one per seed).

    All episodes run in lock-step so the policy sees one batch of observations per step; the policy is
    deterministic (the oracle passes the mean action). A fallen episode stops stepping.
    """
    envs = [make_env() for _ in seeds]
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
    scores = [episode_error(e, env.command) for e, env in zip(errors, envs, strict=True)]
    for env in envs:
        env.close()
    return -float(np.mean(scores))
