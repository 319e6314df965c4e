"""A gymnasium environment, registered when this module is imported: es_ray configs name it
as `env.id: es_ray_plugin_example.envs:PluginCorridor-v0` (gymnasium imports the module)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class Corridor(gym.Env):
    """Walk right along a corridor of `length` cells: +1 at the far end, −0.01 a step; the
    observation is (position, a cue that is +1 in even cells, −1 in odd ones)."""

    action_space = gym.spaces.Discrete(2)  # 0: left, 1: right
    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __init__(self, length: int = 8):
        self.length, self.position = length, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.position = int(self.np_random.integers(0, self.length // 2))
        return self._obs(), {}

    def step(self, action):
        self.position = max(0, self.position + (1 if int(action) == 1 else -1))
        done = self.position >= self.length - 1
        return self._obs(), (1.0 if done else -0.01), done, False, {}

    def _obs(self):
        return np.array([self.position / (self.length - 1), 1.0 - 2.0 * (self.position % 2)], np.float32)


gym.register(id="PluginCorridor-v0", entry_point=Corridor, max_episode_steps=200)
