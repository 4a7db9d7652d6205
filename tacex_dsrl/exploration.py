"""Reward-free exploration (paper section 4.1): a flat collect-and-update loop that can resume.

The env is any gymnasium env with dict observations (``image``, ``tactile``,
``state``) whose step ``info`` reports ``pad_contact``, ``touched``,
``grasped`` (bool per object), ``object_pos`` (n_objects, 3) and
``task_reward``, as ``tasks.explore`` does. The loop stores every transition
with zero reward (``reward="none"``: TacEx exploration, whose learner adds its
own intrinsic reward, and the random baseline) or the task reward
(``reward="task"``, the DrQ baseline). The per-step flags, the object
positions after the step, the episode starts and the task reward are buffer
extras, so the buffer alone holds the run's log: it can be relabelled and
its metrics recomputed later.

A run can stop at any checkpoint (taken at episode ends) and continue
bit for bit: the checkpoint holds the learner, the buffer, every random
stream (torch, the action sampler, the replay sampler, the env's reset
generator) and the history of logged scalars.

Given a ``tacex_dsrl.vector.EnvPool`` of N envs instead of one env, the loop
runs them in episode rounds (the rollout core's ``VectorCollector``, earning
updates as steps start and reordering each round's block of the buffer env
by env): exploration episodes have a fixed length and never terminate, so the
N envs step in lockstep, every transition goes into the one buffer (which
reads as whole episodes), the learner makes ``utd`` updates per env step
collected while the envs step, and checkpoints fall at round ends (all envs
between episodes), so a resumed N-env run equals its uninterrupted twin. Env i of a run of seed s is seeded
``tacex_dsrl.vector.worker_seed(s, i) = s * 1000 + i`` (the pool's factory
builds it so, and its first reset gets that seed).

This module never imports ``tasks``; callers pass envs in.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tacex_dsrl.checkpoint import atomic_write
from tacex_dsrl.config import TrainConfig
from tacex_dsrl.errors import UserError
from tacex_dsrl.learner import SACLearner
from tacex_dsrl.replay import ReplayBuffer
from tacex_dsrl.rollout import (
    Collector,
    Counters,
    StoreFn,
    Transition,
    VectorCollector,
    evaluate,
    mean_return,
    uniform_actions,
)
from tacex_dsrl.types import ObservationSpec
from tacex_dsrl.vector import EnvPool, worker_seed

REWARD_MODES = ("none", "task")
FLAGS = ("pad_contact", "touched", "grasped")
HISTORY_KEYS = (
    "temperature/alpha",
    "bonus/lambda",
    "bonus/gain_z_spread",
    "bonus/intrinsic_reward",
    "losses/dynamics",
    "losses/critic",
)


@dataclass
class ExplorationLog:
    """What an exploration run observed, one row per env step (read back from the buffer).

    Args:
        pad_contact: bool (steps, n_objects), the tactile pads sense object i.
        touched: bool (steps, n_objects), any hand geom touches object i.
        grasped: bool (steps, n_objects), the strict grasp.
        episode_starts: bool (steps,), True on an episode's first step.
        task_rewards: float (steps,), the task reward the env reported.
        info: The last update's logging info.
        history: Logged scalars (alpha, lambda, bonus spread, losses) every ``log_every`` steps.
        grad_steps: Number of learner updates.
        seconds: Wall-clock time of the run, over all its sittings.
    """

    pad_contact: np.ndarray
    touched: np.ndarray
    grasped: np.ndarray
    episode_starts: np.ndarray
    task_rewards: np.ndarray
    info: dict[str, float] = field(default_factory=dict)
    history: list[dict] = field(default_factory=list)
    grad_steps: int = 0
    seconds: float = 0.0


def spec_of(observation_space, modalities: tuple[str, ...] = ("image", "tactile", "state")) -> ObservationSpec:
    """The ObservationSpec of a dict observation space, keeping ``modalities`` (``ObservationSpec.from_space``)."""
    return ObservationSpec.from_space(observation_space, modalities)


def make_buffer(spec: ObservationSpec, action_dim: int, n_objects: int, capacity: int, seed: int = 0) -> ReplayBuffer:
    """A replay buffer with the exploration extras (object positions, contact flags, episode starts, task reward).

    Args:
        spec: Observation modalities stored.
        action_dim: Size of the action.
        n_objects: Objects in the scene.
        capacity: Transitions kept (a run's log is read back from it, so give it the run's steps).
        seed: Sampling seed.
    """
    extras = {
        "next_object_pos": (n_objects, 3),
        **{f: (n_objects,) for f in FLAGS},
        "episode_start": (),
        "task_reward": (),
    }
    return ReplayBuffer(spec, action_dim, capacity, seed=seed, extras=extras)


@dataclass
class _Progress(Counters):
    seconds: float = 0.0
    history: list[dict] = field(default_factory=list)
    info: dict[str, float] = field(default_factory=dict)


def run_exploration(
    env,
    learner: SACLearner | None,
    buffer: ReplayBuffer,
    steps: int,
    cfg: TrainConfig,
    seed: int = 0,
    reward: str = "none",
    checkpoint_dir: Path | None = None,
    checkpoint_every: int = 0,
    log_every: int = 500,
    behaviour: Callable[[dict, bool], np.ndarray] | None = None,
) -> ExplorationLog:
    """Collects ``steps`` env steps, updating ``learner`` ``cfg.utd`` times per step after warm-up.

    The loop body is the rollout core's ``Collector``, or given an ``EnvPool``
    its ``VectorCollector`` in episode rounds (see the module docstring); this
    driver resets episodes (rounds) as they end, logs and checkpoints. With
    ``checkpoint_dir``, a checkpoint is written there at the first episode (round) end after every
    ``checkpoint_every`` steps, and a run that finds one continues from it
    (pass a fresh learner and buffer: both are restored).

    Args:
        env: Dict-observation env reporting pad_contact/touched/grasped/object_pos/task_reward, or an
            ``EnvPool`` of them (env i built with seed ``worker_seed(seed, i)``).
        learner: The exploring learner; None is the random-action baseline.
        buffer: Receives every transition (built with `make_buffer`, capacity >= steps).
        steps: Env steps.
        cfg: Discount, batch size, utd and warm-up (random actions before it).
        seed: Seed of the first reset; the action sampler gets its own stream spawned from it.
        reward: ``"none"`` stores zero reward (reward-free), ``"task"`` the env's.
        checkpoint_dir: Where checkpoints live (None: no checkpoints).
        checkpoint_every: Env steps between checkpoints (0: none).
        log_every: Env steps between rows of the logged-scalar history.
        behaviour: (obs, episode_start) -> action, the actions without a learner
            (or before its warm-up ends); default uniform random in [-1, 1].

    Returns:
        The run's ExplorationLog.
    """
    if reward not in REWARD_MODES:
        raise ValueError(f"unknown reward mode {reward!r}; accepted: {', '.join(REWARD_MODES)}")
    if buffer.capacity < steps:
        raise ValueError(f"the buffer holds {buffer.capacity} transitions, fewer than the run's {steps} steps")
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[1])
    prog = _Progress()
    if checkpoint_dir is not None and (Path(checkpoint_dir) / "state.json").exists():
        prog = _restore(Path(checkpoint_dir), env, learner, buffer, rng)
    args = (buffer, cfg, behaviour or uniform_actions(rng, env.action_space.shape[0]), learner)
    store = _exploration_store(reward, cfg.discount)
    start = time.perf_counter() - prog.seconds
    next_checkpoint = (prog.env_step // checkpoint_every + 1) * checkpoint_every if checkpoint_every else 0

    def logged(before: int, info: dict[str, float]) -> None:
        """Keeps the last update's info, and a history row each time the run passes a multiple of log_every."""
        prog.info = info
        if prog.info and prog.env_step // log_every > before // log_every:
            prog.history.append({"step": prog.env_step, **{k: prog.info[k] for k in HISTORY_KEYS if k in prog.info}})

    def checkpoint_if_due() -> None:
        """At an episode (round) end: a checkpoint once a period has passed since the last one."""
        nonlocal next_checkpoint
        if checkpoint_every and checkpoint_dir is not None and next_checkpoint <= prog.env_step < steps:
            prog.seconds = time.perf_counter() - start
            _save(Path(checkpoint_dir), prog, env, learner, buffer, rng)
            next_checkpoint = (prog.env_step // checkpoint_every + 1) * checkpoint_every

    if isinstance(env, EnvPool):
        rounds = VectorCollector(env, *args, store=store, counters=prog, earn="started", reorder_rounds=True)
        seeds = [worker_seed(seed, i) for i in range(env.n)] if prog.env_step == 0 else None
        while prog.env_step < steps:
            rounds.reset_round(seeds)
            seeds = None
            while rounds.active and prog.env_step < steps:
                before = prog.env_step
                rounds.step(limit=steps - prog.env_step)
                logged(before, rounds.info)
            rounds.end_round()
            checkpoint_if_due()
    else:
        collector = Collector(env, *args, store=store, counters=prog)
        collector.reset(seed=seed if prog.env_step == 0 else None)
        while prog.env_step < steps:
            before = prog.env_step
            t = collector.step()
            logged(before, collector.info)
            if t.done:
                checkpoint_if_due()
                collector.reset()
    prog.seconds = time.perf_counter() - start
    return read_log(buffer, prog.info, prog.history, prog.updates, prog.seconds)


def _exploration_store(reward: str, discount: float) -> StoreFn:
    """Stores zero reward (``"none"``) or the task's, and the step's log (flags, object positions) as extras."""

    def store(t: Transition) -> tuple[float, float, dict]:
        task_r = float(t.rewards[0])
        extras = {
            "next_object_pos": t.info["object_pos"],
            **{f: t.info[f] for f in FLAGS},
            "episode_start": float(t.first),
            "task_reward": task_r,
        }
        return (0.0 if reward == "none" else task_r), discount, extras

    return store


def mixed_behaviour(
    scripted: Callable[[dict, bool], np.ndarray], every: int, action_dim: int, seed: int = 0
) -> Callable[[dict, bool], np.ndarray]:
    """A behaviour for `run_exploration`: ``scripted`` in one episode of every ``every``, uniform random otherwise.

    Tests and benchmarks use it to make contact data at a chosen rate (a
    scripted grasp now and then among random free-space moves).

    Args:
        scripted: (obs, episode_start) -> action, e.g. a scripted grasp.
        every: Episode period of the scripted episodes (the first episode is scripted).
        action_dim: Size of the random actions.
        seed: Seed of the random actions.
    """
    rng, episode = np.random.default_rng(seed), [-1]

    def behaviour(obs: dict, episode_start: bool) -> np.ndarray:
        episode[0] += bool(episode_start)
        if episode[0] % every == 0:
            return scripted(obs, episode_start)
        return rng.uniform(-1.0, 1.0, action_dim).astype(np.float32)

    return behaviour


def read_log(
    buffer: ReplayBuffer,
    info: dict | None = None,
    history: list | None = None,
    grad_steps: int = 0,
    seconds: float = 0.0,
) -> ExplorationLog:
    """The ExplorationLog a buffer made by `make_buffer` holds (the filled part, in order)."""
    flags = {f: buffer.extra(f) > 0.5 for f in FLAGS}
    return ExplorationLog(
        **flags,
        episode_starts=buffer.extra("episode_start") > 0.5,
        task_rewards=buffer.extra("task_reward").astype(np.float64),
        info=dict(info or {}),
        history=list(history or []),
        grad_steps=grad_steps,
        seconds=seconds,
    )


def _save(root: Path, prog: _Progress, env, learner: SACLearner | None, buffer: ReplayBuffer, rng) -> None:
    """Writes a complete checkpoint to root/tmp, then swaps it in: a kill leaves the old one whole.

    A pool's checkpoint lists ``env_rng`` and ``sensors`` env by env and records ``num_envs``.
    """
    tmp, old = root.with_name(root.name + ".tmp"), root.with_name(root.name + ".old")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    buffer.save(tmp / "buffer.safetensors")
    if learner is not None:
        learner.save(tmp / "learner.safetensors")
    state = {
        "step": prog.env_step,
        "transitions": prog.transitions,
        "grad_steps": prog.updates,
        "seconds": prog.seconds,
        "history": prog.history,
        "info": prog.info,
        "action_rng": rng.bit_generator.state,
        "torch_rng": torch.get_rng_state().tolist(),
    }
    if isinstance(env, EnvPool):
        envs = env.apply(env_state)
        state.update(
            num_envs=env.n,
            env_rng=[e["env_rng"] for e in envs],
            sensors=[e["sensors"] for e in envs],
            safety=[e["safety"] for e in envs],
        )
    else:
        state.update(env_state(env))
    atomic_write(tmp / "state.json", lambda p: Path(p).write_text(json.dumps(state)))
    if root.exists():
        root.rename(old)
    tmp.rename(root)
    shutil.rmtree(old, ignore_errors=True)


def checkpoint_num_envs(root: Path) -> int | None:
    """How many envs wrote the exploration checkpoint in ``root`` (1 for a single env), or None without one."""
    path = Path(root) / "state.json"
    return int(json.loads(path.read_text()).get("num_envs", 1)) if path.exists() else None


def _restore(root: Path, env, learner: SACLearner | None, buffer: ReplayBuffer, rng):
    state = json.loads((root / "state.json").read_text())
    n = env.n if isinstance(env, EnvPool) else 1
    if state.get("num_envs", 1) != n:
        raise UserError(
            f"the checkpoint in {root} was written with --num-envs {state.get('num_envs', 1)}, this run has {n}; "
            "resume with the same --num-envs or start afresh"
        )
    restored = ReplayBuffer.load(root / "buffer.safetensors")
    if restored.spec != buffer.spec or restored.capacity != buffer.capacity or restored.extras != buffer.extras:
        raise UserError(
            f"the checkpoint in {root} was written by a run with another buffer "
            f"({restored.spec}, capacity {restored.capacity}); resume with the same settings or start afresh"
        )
    if isinstance(env, EnvPool):
        safety = state.get("safety", [[]] * env.n)  # checkpoints written before the force figures were kept
        saved = [
            {"env_rng": r, "sensors": s, "safety": f} for r, s, f in zip(state["env_rng"], state["sensors"], safety)
        ]
        env.apply(restore_env_state, [(e, str(root)) for e in saved])
    else:
        saved_env = {k: state[k] for k in ("env_rng", "sensors", "safety") if k in state}
        restore_env_state(env, {"sensors": [], **saved_env}, str(root))
    buffer.restore_from(restored)
    if learner is not None:
        learner.load(root / "learner.safetensors")
    rng.bit_generator.state = state["action_rng"]
    torch.set_rng_state(torch.tensor(state["torch_rng"], dtype=torch.uint8))
    return _Progress(
        env_step=state["step"],
        transitions=state.get("transitions", state["step"]),
        updates=state["grad_steps"],
        seconds=state["seconds"],
        history=state["history"],
        info=state["info"],
    )


def env_state(env) -> dict[str, Any]:
    """What a checkpoint keeps of one env: its reset generator, its sensor wrappers' state and its force cap's counts.

    Module-level, so an ``EnvPool`` can ``apply`` it in each worker.
    """
    return {
        "env_rng": env.unwrapped.get_rng_state(),
        "sensors": [w.get_sensor_state() for w in _sensor_wrappers(env)],
        "safety": [w.get_counter_state() for w in _wrappers_with(env, "get_counter_state")],
    }


def restore_env_state(env, state: dict[str, Any], root: str = "the checkpoint") -> None:
    """Restores what `env_state` returned.

    Args:
        env: The env (behind the same sensor wrappers).
        state: `env_state`'s dict.
        root: The checkpoint directory, for the error message.

    Raises:
        UserError: The env has another number of sensor wrappers than the saved one.
    """
    sensors = _sensor_wrappers(env)
    if len(sensors) != len(state["sensors"]):
        raise UserError(
            f"the checkpoint in {root} was written with {len(state['sensors'])} sensor corruption "
            f"wrapper(s), this run has {len(sensors)}; resume with the same --tactile-noise or start afresh"
        )
    env.unwrapped.set_rng_state(state["env_rng"])
    for wrapper, sensor in zip(sensors, state["sensors"]):
        wrapper.set_sensor_state(sensor)
    caps, counts = _wrappers_with(env, "get_counter_state"), state.get("safety", [])
    if len(caps) == len(counts):  # an older checkpoint kept none: its run reports the figures since the resume
        for wrapper, count in zip(caps, counts):
            wrapper.set_counter_state(count)


def _sensor_wrappers(env) -> list:
    """The wrappers around ``env`` that keep sensor state of their own (``get_sensor_state``), outermost first.

    A resumed run restores them, so a corrupted sensor's drift and noise stream continue as uninterrupted.
    """
    return _wrappers_with(env, "get_sensor_state")


def _wrappers_with(env, method: str) -> list:
    """The wrappers around ``env`` whose class defines ``method``, outermost first."""
    found = []
    while env is not None and env is not getattr(env, "unwrapped", None):
        if hasattr(type(env), method):
            found.append(env)
        env = getattr(env, "env", None)
    return found


@torch.no_grad()
def contact_diagnostics(learner, buffer: ReplayBuffer, n: int = 256, seed: int = 0) -> dict:
    """The learner's information gain on pad-contact transitions against free-space ones.

    Free transitions are those whose hand touches nothing. Each modality gets
    ``sigma_contact`` / ``sigma_free`` (mean ||sigma^k||, standardized targets)
    and ``gain_contact`` / ``gain_free`` (mean I^k of the learner's aggregation),
    plus the z-scored weighted bonus on each set and its spread over the buffer.

    Args:
        learner: A learner with ``information_gain`` (MaxInfoSAC); others give {}.
        buffer: An exploration buffer (`make_buffer`).
        n: At most this many transitions of each kind.
        seed: Seed of the subsample.

    Returns:
        ``{"modalities": {name: {sigma_contact, sigma_free, gain_contact, gain_free}}, "bonus_contact",
        "bonus_free", "bonus_spread", "n_contact", "n_free"}``, or {} without an ensemble or contact data.
    """
    if not hasattr(learner, "information_gain") or len(buffer) == 0:
        return {}
    rng = np.random.default_rng(seed)
    pad = buffer.extra("pad_contact").any(-1) > 0.5 if "pad_contact" in buffer.extras else np.zeros(len(buffer), bool)
    free = ~(buffer.extra("touched").any(-1) > 0.5) & ~pad
    sets = {"contact": np.flatnonzero(pad), "free": np.flatnonzero(free)}
    if not len(sets["contact"]) or not len(sets["free"]):
        return {"n_contact": int(len(sets["contact"])), "n_free": int(len(sets["free"]))}
    out: dict = {"modalities": {}}
    for name, idx in sets.items():
        idx = rng.choice(idx, size=min(n, len(idx)), replace=False)
        b = buffer.batch_at(idx, learner.device)
        g = learner.information_gain(b.obs, b.actions)
        out[f"bonus_{name}"] = g["bonus"].mean().item()
        out[f"n_{name}"] = int(len(sets[name]))
        for key, value in g.items():
            if "/" in key and not key.endswith("/gain"):
                kind, mod = key.split("/")
                out["modalities"].setdefault(mod, {})[f"{kind}_{name}"] = value.mean().item()
    sample = buffer.batch_at(rng.integers(0, len(buffer), min(n, len(buffer))), learner.device)
    out["bonus_spread"] = learner.information_gain(sample.obs, sample.actions)["bonus"].std().item()
    return out


def evaluate_policy(env, learner: SACLearner, episodes: int, seed: int = 10_000) -> float:
    """Mean undiscounted task return of ``episodes`` deterministic-policy episodes.

    Args:
        env: Dict-observation env (its own instance, not the collecting one).
        learner: Acts with its mean action.
        episodes: Number of episodes; episode i resets with ``seed + i``.
        seed: First reset seed.
    """
    act = lambda obs: learner.act(learner.spec.observation(obs, learner.device), deterministic=True)[0].cpu().numpy()  # noqa: E731
    return mean_return(evaluate(env, act, episodes, seed))
