"""Reward-free exploration (paper section 4.1): a flat collect-and-update loop.

The env is any gymnasium env with dict observations (``image``, ``tactile``,
``state``) whose step ``info`` reports ``touched``, ``grasped`` (bool per
object), ``object_pos`` (n_objects, 3) and ``task_reward``, as
``tasks.explore`` does. The loop stores every transition with zero reward
(``reward="none"``, TacEx exploration and the random baseline) or the task
reward (``reward="task"``, the DrQ baseline), and keeps the object positions
after the step and the touched/grasped flags as buffer extras, so the buffer
can be relabelled and its metrics recomputed later.

This module never imports ``tasks``; callers pass envs in.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from tacex_dsrl.config import TrainConfig
from tacex_dsrl.learner import SACLearner
from tacex_dsrl.replay import ReplayBuffer
from tacex_dsrl.types import Observation, ObservationSpec

REWARD_MODES = ("none", "task")


@dataclass
class ExplorationLog:
    """What an exploration run observed, one row per env step.

    Args:
        touched: bool (steps, n_objects).
        grasped: bool (steps, n_objects).
        episode_starts: bool (steps,), True on an episode's first step.
        task_rewards: float (steps,), the task reward the env reported (logged
            even when it was not given to the learner).
        info: The last update's logging info.
        grad_steps: Number of learner updates.
        seconds: Wall-clock time of the run.
    """

    touched: np.ndarray
    grasped: np.ndarray
    episode_starts: np.ndarray
    task_rewards: np.ndarray
    info: dict[str, float] = field(default_factory=dict)
    grad_steps: int = 0
    seconds: float = 0.0


def spec_of(observation_space, modalities: tuple[str, ...] = ("image", "tactile", "state")) -> ObservationSpec:
    """The ObservationSpec of a dict observation space, keeping ``modalities``.

    Args:
        observation_space: A gymnasium Dict space with image/tactile/state keys.
        modalities: Which of them the learner reads.
    """
    spaces = observation_space.spaces
    get = lambda k: tuple(spaces[k].shape) if k in modalities and k in spaces else None  # noqa: E731
    state = get("state")
    return ObservationSpec(image_shape=get("image"), tactile_shape=get("tactile"), state_dim=state[0] if state else None)


def to_observation(obs: dict[str, np.ndarray], spec: ObservationSpec) -> Observation:
    """A batch-of-one Observation from an env observation dict."""
    def t(key: str, present) -> torch.Tensor | None:
        return torch.as_tensor(np.asarray(obs[key]))[None] if present else None

    return Observation(t("image", spec.image_shape), t("tactile", spec.tactile_shape), t("state", spec.state_dim))


def make_buffer(spec: ObservationSpec, action_dim: int, n_objects: int, capacity: int, seed: int = 0) -> ReplayBuffer:
    """A replay buffer with the exploration extras (object positions, touched, grasped).

    Args:
        spec: Observation modalities stored.
        action_dim: Size of the action.
        n_objects: Objects in the scene.
        capacity: Transitions kept.
        seed: Sampling seed.
    """
    extras = {"next_object_pos": (n_objects, 3), "touched": (n_objects,), "grasped": (n_objects,)}
    return ReplayBuffer(spec, action_dim, capacity, seed=seed, extras=extras)


def _select(obs: dict, spec: ObservationSpec) -> dict:
    keys = [k for k, s in (("image", spec.image_shape), ("tactile", spec.tactile_shape), ("state", spec.state_dim)) if s]
    return {k: obs[k] for k in keys}


def run_exploration(env, learner: SACLearner | None, buffer: ReplayBuffer, steps: int, cfg: TrainConfig,
                    seed: int = 0, reward: str = "none") -> ExplorationLog:
    """Collects ``steps`` env steps, updating ``learner`` ``cfg.utd`` times per step after warm-up.

    Args:
        env: Dict-observation env reporting touched/grasped/object_pos/task_reward.
        learner: The exploring learner; None is the random-action baseline.
        buffer: Receives every transition (built with `make_buffer`).
        steps: Env steps.
        cfg: Discount, batch size, utd and warm-up (random actions before it).
        seed: Seed of the first reset and of the random actions.
        reward: ``"none"`` stores zero reward (reward-free), ``"task"`` the env's.

    Returns:
        The run's ExplorationLog.
    """
    if reward not in REWARD_MODES:
        raise ValueError(f"unknown reward mode {reward!r}; accepted: {', '.join(REWARD_MODES)}")
    rng, start = np.random.default_rng(seed), time.perf_counter()
    adim = env.action_space.shape[0]
    rows: dict[str, list] = {"touched": [], "grasped": [], "episode_starts": [], "task_rewards": []}
    log = ExplorationLog(*(np.zeros(0) for _ in range(4)))
    obs, _ = env.reset(seed=seed)
    first = True
    for t in range(steps):
        if learner is None or t < cfg.warmup_steps:
            action = rng.uniform(-1.0, 1.0, adim).astype(np.float32)
        else:
            action = learner.act(to_observation(obs, buffer.spec))[0].cpu().numpy()
        next_obs, task_r, terminated, truncated, info = env.step(action)
        r = 0.0 if reward == "none" else float(task_r)
        extras = {"next_object_pos": info["object_pos"], "touched": info["touched"], "grasped": info["grasped"]}
        buffer.add(_select(obs, buffer.spec), action, r, cfg.discount, terminated, _select(next_obs, buffer.spec), extras)
        for key, value in (("touched", info["touched"]), ("grasped", info["grasped"]),
                           ("episode_starts", first), ("task_rewards", float(task_r))):
            rows[key].append(value)
        first = terminated or truncated
        obs = env.reset()[0] if first else next_obs
        if learner is not None and t >= cfg.warmup_steps:
            for _ in range(cfg.utd):
                log.info = learner.update(buffer.sample(cfg.batch_size, learner.device))
                log.grad_steps += 1
    log.touched, log.grasped = np.array(rows["touched"], bool), np.array(rows["grasped"], bool)
    log.episode_starts, log.task_rewards = np.array(rows["episode_starts"], bool), np.array(rows["task_rewards"])
    log.seconds = time.perf_counter() - start
    return log


def evaluate_policy(env, learner: SACLearner, episodes: int, seed: int = 10_000) -> float:
    """Mean undiscounted task return of ``episodes`` deterministic-policy episodes.

    Args:
        env: Dict-observation env (its own instance, not the collecting one).
        learner: Acts with its mean action.
        episodes: Number of episodes; episode i resets with ``seed + i``.
        seed: First reset seed.
    """
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        done, total = False, 0.0
        while not done:
            action = learner.act(to_observation(obs, learner.spec), deterministic=True)[0].cpu().numpy()
            obs, r, terminated, truncated, _ = env.step(action)
            total += float(r)
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))
