"""The sparse reward: 1 on every step the fingertip is within the success distance of the target."""

import numpy as np

SUCCESS_DISTANCE = 0.05  # the same threshold as env.py's success predicate


def compute_reward(state, action):
    success = float(np.linalg.norm(state["fingertip_pos"] - state["target_pos"]) < SUCCESS_DISTANCE)
    return success, {"success": success}
