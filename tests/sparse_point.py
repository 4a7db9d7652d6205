"""A small sparse-reward gymnasium task for exploration tests.

A point moves in [-1, 1]^2 from the corner (-0.9, -0.9); reward 1 only
within 0.05 of (0.9, 0.9), which undirected exploration never reaches in a
test budget. The observation adds four smooth nonlinear features of the
position, so next-observation dynamics are nonlinear and a learned model
cannot extrapolate them to unvisited regions (with linear dynamics the
epistemic uncertainty would vanish everywhere and no information-seeking
method could do better than random).
"""

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class SparsePointEnv(gym.Env):
    observation_space = spaces.Box(-1.0, 1.0, (6,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __init__(self, horizon: int = 100):
        self.horizon = horizon

    def _obs(self):
        x, y = self.p
        return np.array([x, y, np.sin(3 * x + 1), np.cos(4 * y), np.sin(5 * x * y), np.cos(3 * (x + y))], np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.p = np.array([-0.9, -0.9], np.float32)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.p = np.clip(self.p + 0.05 * np.clip(action, -1, 1), -1, 1).astype(np.float32)
        self.t += 1
        reward = float(np.linalg.norm(self.p - 0.9) < 0.05)
        return self._obs(), reward, reward > 0, self.t >= self.horizon, {}


def coverage(states, bins: int = 20) -> float:
    """Fraction of a bins x bins grid over the position square that was visited."""
    s = np.asarray(states)[:, :2]
    cells = np.clip(((s + 1) / 2 * bins).astype(int), 0, bins - 1)
    return len(set(map(tuple, cells))) / bins**2
