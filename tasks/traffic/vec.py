"""The network's intersections as the sub-envs of one SB3 VecEnv: one learner's parameters, N agents.

Each sub-env is one intersection: its own observation row, its own action, its own packed state (so the
oracle's reward relay asks the candidate for that intersection's reward alone), and the shared episode
end. This is how one SB3 model trains every intersection of the network with parameter sharing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from tasks.state import EPISODE_KEY, STATE_KEY
from tasks.traffic.networks import Network
from tasks.traffic.simulation import NetworkEnv, row_spaces


class IntersectionVecEnv(VecEnv):
    def __init__(self, network: Network, record_dir: Path | None = None):
        self.env = NetworkEnv(network, record_dir)
        n, *_ = network.dims
        self.render_mode = None
        super().__init__(n, *row_spaces(network))
        self._actions = np.zeros(n, dtype=np.int64)

    def reset(self):
        seed = self._seeds[0]
        obs, _ = self.env.reset(seed=seed)
        self._reset_seeds()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)

    def step_wait(self):
        obs, _, _, done, info = self.env.step(self._actions)
        states = info[STATE_KEY]
        infos = [{STATE_KEY: states[i]} for i in range(self.num_envs)]
        dones = np.full(self.num_envs, done)
        if done:
            for i, row in enumerate(infos):
                row["terminal_observation"] = obs[i]
                row["TimeLimit.truncated"] = True
            infos[0][EPISODE_KEY] = info[EPISODE_KEY]
            obs, _ = self.env.reset()
        return obs, np.zeros(self.num_envs, dtype=np.float32), dones, infos

    def close(self) -> None:
        self.env.close()

    def get_attr(self, attr_name, indices=None):
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        return [
            getattr(self.env, method_name)(*method_args, **method_kwargs) for _ in self._get_indices(indices)
        ]

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._get_indices(indices)]
