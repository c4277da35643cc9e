"""Reacher's own hand-written reward (gymnasium Reacher-v5), rewritten to the reward contract."""

import numpy as np


def compute_reward(state, action):
    # Reacher-v5 pays the negative fingertip-to-target distance after the step, minus the squared torque.
    distance = np.linalg.norm(state["fingertip_pos"] - state["target_pos"])
    distance_term = -1.0 * distance
    control_term = -1.0 * float(np.square(action).sum())
    return distance_term + control_term, {"distance": distance_term, "control": control_term}
