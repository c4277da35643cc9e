"""Ant-v5's own reward, rewritten to the reward contract and to velocity tracking.

Ant-v5 pays forward speed + 1 per healthy step - 0.5 |a|^2 - a small contact cost, where a is the
motors' normalised torque. Here the forward speed term gives way to Isaac Lab's velocity-tracking
terms (locomotion/velocity/velocity_env_cfg.py: track_lin_vel_xy_exp, weight 1, and
track_ang_vel_z_exp, weight 0.5, both exp(-error^2 / 0.25)) and its two base-motion penalties
(lin_vel_z_l2, weight -2; ang_vel_xy_l2, weight -0.05). Ant-v5's healthy reward stays as it is, and
its control cost is charged on the servos' torque normalised the same way (torque / 150, the motors'
gear). The contact cost (at most ~0.04 a step) is left out: the state carries only the feet's contact
forces.
"""

import numpy as np


def compute_reward(state, action):
    lin_error = np.sum(np.square(state["base_lin_vel"][:2] - state["command_lin_vel"]))
    yaw_error = float(np.square(state["base_yaw_rate"] - state["command_yaw_rate"]))
    track_lin_vel = 1.0 * float(np.exp(-lin_error / 0.25))
    track_yaw_rate = 0.5 * float(np.exp(-yaw_error / 0.25))
    healthy = 1.0 - float(state["fell"])
    control = -0.5 * float(np.sum(np.square(state["joint_torque"] / 150.0)))
    vertical_speed = -2.0 * float(state["base_lin_vel"][2] ** 2)
    roll_pitch_rate = -0.05 * float(np.sum(np.square(state["base_ang_vel"][:2])))
    terms = {
        "track_lin_vel": track_lin_vel,
        "track_yaw_rate": track_yaw_rate,
        "healthy": healthy,
        "control": control,
        "vertical_speed": vertical_speed,
        "roll_pitch_rate": roll_pitch_rate,
    }
    return sum(terms.values()), terms
