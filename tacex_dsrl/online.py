"""A flat online training loop for gymnasium environments with vector observations.

Used by the learning tests (Pendulum, MountainCar) and as the reference for
the DSRL loop: act, step, store, then ``utd`` updates per env step after
``warmup_steps``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from tacex_dsrl.config import TrainConfig
from tacex_dsrl.learner import SACLearner
from tacex_dsrl.replay import ReplayBuffer
from tacex_dsrl.types import Observation


@dataclass
class History:
    """What an online run observed.

    Args:
        episode_returns: Undiscounted return of each finished episode.
        states: Every observed state, (steps, d).
        infos: The last update's logging info.
    """

    episode_returns: list[float] = field(default_factory=list)
    states: list[np.ndarray] = field(default_factory=list)
    infos: dict[str, float] = field(default_factory=dict)


def run_online(env, learner: SACLearner, buffer: ReplayBuffer, steps: int, cfg: TrainConfig, seed: int = 0) -> History:
    """Trains ``learner`` online on a vector-observation env for ``steps`` env steps.

    Args:
        env: A gymnasium env with a Box observation and a Box action space
            symmetric around 0 (actions are scaled from +-action_magnitude).
        learner: The learner; its ``cfg.sac.action_magnitude`` bounds the actions.
        buffer: Replay buffer over ``{"state": obs}``.
        steps: Number of env steps.
        cfg: Schedule: batch size, discount, utd, warmup.
        seed: Seed of the first reset (and of the random warm-up actions).

    Returns:
        The run's History.
    """
    rng = np.random.default_rng(seed)
    scale = env.action_space.high / learner.cfg.sac.action_magnitude
    hist = History()
    obs, _ = env.reset(seed=seed)
    ep_return = 0.0
    for t in range(steps):
        hist.states.append(np.asarray(obs, dtype=np.float32))
        if t < cfg.warmup_steps:
            action = rng.uniform(-1, 1, size=learner.action_dim).astype(np.float32) * learner.cfg.sac.action_magnitude
        else:
            state = torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0)
            action = learner.act(Observation(state=state))[0].cpu().numpy()
        next_obs, reward, terminated, truncated, _ = env.step(action * scale)
        buffer.add({"state": obs}, action, float(reward), cfg.discount, terminated, {"state": next_obs})
        ep_return += float(reward)
        obs = next_obs
        if terminated or truncated:
            hist.episode_returns.append(ep_return)
            ep_return = 0.0
            obs, _ = env.reset()
        if t >= cfg.warmup_steps:
            for _ in range(cfg.utd):
                hist.infos = learner.update(buffer.sample(cfg.batch_size, learner.device))
    return hist


def evaluate(env, learner: SACLearner, episodes: int, seed: int = 1000) -> list[float]:
    """Returns of ``episodes`` deterministic-policy episodes.

    Args:
        env: The gymnasium env.
        learner: The learner to act with (mean action).
        episodes: Number of episodes.
        seed: Seed of the first reset; episode i uses seed + i.
    """
    scale = env.action_space.high / learner.cfg.sac.action_magnitude
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        done, total = False, 0.0
        while not done:
            state = torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0)
            action = learner.act(Observation(state=state), deterministic=True)[0].cpu().numpy()
            obs, reward, terminated, truncated, _ = env.step(action * scale)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return returns
