"""A scripted grasp for the exploration scenes: the contact data of tests and benchmarks.

`ScriptedGrasp` reads the object's true position (privileged, never given to
a learner) at the start of an episode and moves the pads above it, down
around it, closes, and lifts it 10 cm: `LENGTH` steps in all. Set
``max_episode_steps=ScriptedGrasp.LENGTH`` so that one grasp fills one episode.
"""

from __future__ import annotations

import numpy as np

from tasks.explore.env import MAX_DELTA


class ScriptedGrasp:
    """Hover 15 steps at 10 cm, descend 12, close 10, lift 15 (52 steps).

    Args:
        env: An `ExploreEnv` (or a wrapper of one).
        index: Which object to grasp.
    """

    PHASES = (("hover", -1.0, 15), ("object", -1.0, 12), ("object", 1.0, 10), ("lift", 1.0, 15))
    LENGTH = sum(n for *_, n in PHASES)

    def __init__(self, env, index: int = 0) -> None:
        self.env, self.index, self.t = env.unwrapped, index, 0
        self._plan: list[tuple[np.ndarray, float]] = []

    def reset(self) -> None:
        """Reads the object's position: call after ``env.reset``."""
        p = self.env.object_positions()[self.index].astype(np.float64)
        goals = {"hover": np.array([p[0], p[1], 0.10]), "object": p, "lift": p + [0.0, 0.0, 0.10]}
        self._plan = [(goals[g], grip) for g, grip, n in self.PHASES for _ in range(n)]
        self.t = 0

    def __call__(self, obs: dict, episode_start: bool = False) -> np.ndarray:
        """The action ``[dx, dy, dz, grip]`` for this step (after `LENGTH` steps: hold).

        Args:
            obs: The env observation.
            episode_start: True on an episode's first step: re-reads the object position.
        """
        if episode_start or not self._plan:
            self.reset()
        target, grip = self._plan[min(self.t, len(self._plan) - 1)]
        self.t += 1
        move = np.clip((target - obs["state"][:3]) / MAX_DELTA, -1.0, 1.0)
        return np.array([*move, grip], np.float32)
