"""The rollout core: the one path by which every loop steps, stores, updates and evaluates.

- ``ChunkedEnv`` turns "decode a chunk, run its first ``query_frequency``
  actions" into one env step whose action is the noise (or the steering
  action w that maps to it). DSRL training, DSRL evaluation and VLA
  evaluation all step through it, so a chunk is executed in one place.
- ``Collector`` is the loop body every trainer shares: act (warm-up or
  learner), step, store the transition, then ``utd`` updates. Drivers
  (``online.run_online``, ``exploration.run_exploration``,
  ``dsrl.train_dsrl``) only decide when episodes reset and what happens at
  their ends (checkpoints, evaluations, logs).
- ``VectorCollector`` is the same body over the N envs of a pool
  (``ChunkedEnvPool`` for DSRL, ``tacex_dsrl.vector.EnvPool`` for
  exploration) in episode rounds: one batched act per step, the learner's
  updates running while the envs step. Both drivers configure it (which
  updates a step runs, ``earn``; whether a round's block of the buffer is
  reordered env by env, ``reorder_rounds``) instead of keeping loops of
  their own.
- ``run_episode`` / ``evaluate`` run whole episodes of a policy and return
  per-episode statistics.

Observations reach learners and buffers through ``ObservationSpec.convert``
and ``ObservationSpec.observation`` (``tacex_dsrl.types``), nowhere else.

Warm-up is counted in env steps: the learner acts once ``warmup_steps`` env
steps are collected, and from the transition that completes them on, each
transition is followed by ``utd`` updates.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from tacex_dsrl.config import TrainConfig
from tacex_dsrl.replay import ReplayBuffer, chunk_return
from tacex_dsrl.types import Batch

Recorder = Callable[[Any, dict], None]  # (env, obs) -> None, called after the reset and after every env step


class _EnvView:
    """Forwards what it does not define to ``self.env`` (gymnasium's wrapper reach, without its checks)."""

    env: Any
    _own: tuple[str, ...] = ("env",)  # attributes set in __init__: never forwarded (unpickling looks them up first)

    @property
    def unwrapped(self):
        return self.env.unwrapped

    def __getattr__(self, name: str):
        if name in self._own:
            raise AttributeError(name)
        return getattr(self.env, name)


class ChunkRunner(_EnvView):
    """Runs whole action chunks on one env: what ``ChunkedEnv`` executes, and what an ``EnvPool`` worker holds.

    ``run_chunk(actions)`` runs the actions one env step each; cameras render only
    for the chunk's last step (``env.unwrapped.request_images()``), and after a
    step that ends the episode early (``render_images``), so the returned
    observation always holds the chunk's final frame. Decoding stays with the
    caller (the parent process of a pool), so N envs' chunks can come from one
    batched decode.

    Args:
        env: The task env (dict observations; ``request_images`` / ``render_images`` on ``unwrapped`` if it renders
            on request).
        recorder: Called with (env, obs) after the reset and every env step, with images rendered every step
            (a video); None records nothing. It can be set between episodes.
    """

    def __init__(self, env, recorder: Recorder | None = None) -> None:
        self.env, self.recorder = env, recorder

    def get_attr(self, name: str, default: Any = None) -> Any:
        """An attribute of the unwrapped env, or ``default`` (``EnvPool.call("get_attr", [(name,)])`` reads one)."""
        return getattr(self.env.unwrapped, name, default)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Resets the env (its observation, with the images a reset renders, is the first query's)."""
        obs, info = self.env.reset(seed=seed) if options is None else self.env.reset(seed=seed, options=options)
        if self.recorder is not None:
            self.recorder(self.env, obs)
        return obs, info

    def run_chunk(self, actions) -> tuple[dict, float, bool, bool, dict]:
        """Runs ``actions`` (k, action_dim) until they are spent or the episode ends.

        Args:
            actions: The env actions of one chunk, already cut to the query frequency.

        Returns:
            (the last observation, summed reward, terminated, truncated, the last info with ``rewards``:
            the per-env-step rewards, and ``images_fresh`` after an early end).
        """
        renders = hasattr(self.unwrapped, "request_images")
        rewards: list[float] = []
        obs: dict = {}
        terminated, truncated, info = False, False, {}
        for k, env_action in enumerate(actions):
            if renders and (self.recorder is not None or k == len(actions) - 1):
                self.unwrapped.request_images()
            obs, reward, terminated, truncated, info = self.env.step(env_action)
            rewards.append(float(reward))
            if self.recorder is not None:
                self.recorder(self.env, obs)
            if terminated or truncated:
                break
        if len(rewards) < len(actions) and "image" in obs and hasattr(self.unwrapped, "render_images"):
            obs, info = {**obs, **self.unwrapped.render_images()}, {**info, "images_fresh": True}
        return obs, float(sum(rewards)), bool(terminated), bool(truncated), {**info, "rewards": rewards}

    def close(self) -> None:
        self.env.close()


class ChunkedEnv(_EnvView):
    """An env whose step decodes one action chunk and executes its first ``query_frequency`` actions.

    The decoder reads the observation of the query (the reset's or the
    previous chunk's last one); a ``ChunkRunner`` executes the chunk (cameras
    render only for the next query's observation, see there).
    ``info["rewards"]`` lists the per-env-step rewards (the chunk transition's
    discount is gamma**len).

    Args:
        env: The task env (dict observations; ``request_images`` / ``render_images`` on ``unwrapped`` if it renders
            on request).
        decoder: Frozen VLA with ``decode(observation, noise) -> (1, chunk_len, action_dim)``.
        query_frequency: Actions executed per chunk (paper: 20).
        to_noise: Maps a step's action to the decoder's noise (DSRL: the steering action w); None: the action is
            the noise tensor itself.
        recorder: Called with (env, obs) after the reset and every env step, with images rendered every step
            (a video); None records nothing. It can be set between episodes.
    """

    _own = ("env", "runner")

    def __init__(
        self,
        env,
        decoder,
        query_frequency: int,
        to_noise: Callable[[Any], torch.Tensor] | None = None,
        recorder: Recorder | None = None,
    ) -> None:
        self.runner = ChunkRunner(env, recorder)
        self.env, self.decoder, self.query_frequency, self.to_noise = env, decoder, query_frequency, to_noise
        self.obs: dict | None = None

    @property
    def recorder(self) -> Recorder | None:
        return self.runner.recorder

    @recorder.setter
    def recorder(self, recorder: Recorder | None) -> None:
        self.runner.recorder = recorder

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Resets the env (its observation, with the images a reset renders, is the first query's)."""
        self.obs, info = self.runner.reset(seed=seed, options=options)
        return self.obs, info

    def step(self, action) -> tuple[dict, float, bool, bool, dict]:
        """Decodes the chunk for ``action`` and runs it; returns (obs, summed reward, terminated, truncated, info)."""
        if self.obs is None:
            raise RuntimeError("ChunkedEnv.step needs an observation: call reset() first")
        noise = action if self.to_noise is None else self.to_noise(action)
        chunk = self.decoder.decode(self.obs, noise)[0, : self.query_frequency].double().numpy()
        result = self.runner.run_chunk(chunk)
        self.obs = result[0]
        return result

    def close(self) -> None:
        self.env.close()


def stack_observations(observations: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """N env observation dicts as one dict batched along a new leading axis (the arrays every one of them has).

    Args:
        observations: Observations with the same keys and shapes.
    """
    first = observations[0]
    return {
        key: np.stack([np.asarray(o[key]) for o in observations])
        for key in first
        if isinstance(first[key], np.ndarray | np.generic | float | int) and all(key in o for o in observations)
    }


class ChunkedEnvPool:
    """``ChunkedEnv`` over the N envs of an ``EnvPool``: one batched decode per query, the chunks run in parallel.

    The pool's workers hold ``ChunkRunner`` envs. ``step_async`` decodes the
    chunks of the envs it is given with ONE ``decoder.decode`` call (the
    stacked observations and their noises, batch K) in this process, then
    starts ``run_chunk`` on each of those workers and returns; ``step_wait``
    collects the results. Between the two the caller is free (DSRL training
    runs its learner updates there). There is no autoreset: the caller resets
    envs when it wants, and an env whose episode has ended is left out of the
    ``indices`` until then.

    Args:
        pool: An ``tacex_dsrl.vector.EnvPool`` whose envs are ``ChunkRunner`` objects.
        decoder: Frozen VLA with ``decode(batched observation, noise (K, chunk_len, noise_dim))``.
        query_frequency: Actions executed per chunk.
        to_noise: Maps one env's action to its (1, chunk_len, noise_dim) noise; None: the actions are the
            noises, a (K, chunk_len, noise_dim) tensor or K tensors of (1, chunk_len, noise_dim).
    """

    def __init__(
        self, pool, decoder, query_frequency: int, to_noise: Callable[[Any], torch.Tensor] | None = None
    ) -> None:
        self.pool, self.decoder, self.query_frequency, self.to_noise = pool, decoder, query_frequency, to_noise
        self.obs: list[dict | None] = [None] * pool.n
        self._pending: list[int] | None = None

    @property
    def n(self) -> int:
        """Number of envs."""
        return self.pool.n

    def get_attr(self, name: str, index: int = 0) -> Any:
        """An attribute of env ``index``'s unwrapped env (e.g. ``task_description``), None if it has none."""
        return self.pool.call("get_attr", [(name,)], indices=[index])[0]

    def reset(self, seeds: Sequence[int | None], indices: Sequence[int] | None = None) -> list[tuple[dict, dict]]:
        """Resets the envs ``indices`` (all if None) with ``seeds``; returns their (obs, info)."""
        indices = list(range(self.n)) if indices is None else list(indices)
        results = self.pool.reset(list(seeds), indices=indices)
        for i, (obs, _) in zip(indices, results, strict=True):
            self.obs[i] = obs
        return results

    def step_async(self, actions: Sequence[Any], indices: Sequence[int] | None = None) -> None:
        """Decodes the chunks of envs ``indices`` (all if None) in one batch and starts running them."""
        indices = list(range(self.n)) if indices is None else list(indices)
        if self._pending is not None:
            raise RuntimeError("ChunkedEnvPool.step_async was called twice; call step_wait() first")
        observations = [o for o in (self.obs[i] for i in indices) if o is not None]
        if len(observations) < len(indices):
            raise RuntimeError("ChunkedEnvPool.step_async needs an observation of every env: reset them first")
        if self.to_noise is not None:
            noise = torch.cat([self.to_noise(a) for a in actions])
        else:
            noise = actions if isinstance(actions, torch.Tensor) else torch.cat(list(actions))
        chunks = self.decoder.decode(stack_observations(observations), noise)[:, : self.query_frequency]
        chunks = chunks.double().numpy()
        self.pool.call_async("run_chunk", [(chunk,) for chunk in chunks], indices)
        self._pending = indices

    def step_wait(self) -> list[tuple[dict, float, bool, bool, dict]]:
        """The (obs, summed reward, terminated, truncated, info) of each env ``step_async`` started, in its order."""
        if self._pending is None:
            raise RuntimeError("ChunkedEnvPool.step_wait has no chunks running; call step_async() first")
        indices, self._pending = self._pending, None
        results = self.pool.call_wait()
        for i, result in zip(indices, results, strict=True):
            self.obs[i] = result[0]
        return results

    def step(self, actions: Sequence[Any], indices: Sequence[int] | None = None) -> list:
        """``step_async`` then ``step_wait``."""
        self.step_async(actions, indices)
        return self.step_wait()

    def close(self) -> None:
        self.pool.close()


class ImagesOnDemandEnv(_EnvView):
    """A per-step env for a policy that reads cameras only sometimes (LeRobot's ``select_action`` policies).

    Before each step it asks ``wants_images()`` whether the observation that
    step returns will reach the model, and requests a render only then (a
    policy spending its action queue does not need frames). With a recorder,
    every step renders and is recorded, as in ``ChunkedEnv``.

    Args:
        env: The env (``request_images`` on ``unwrapped`` if it renders on request).
        wants_images: () -> bool, asked before each step (after the action was chosen).
        on_reset: Called before each reset (e.g. to clear the policy's action queue).
        recorder: (env, obs) -> None after the reset and every step, or None.
    """

    def __init__(
        self,
        env,
        wants_images: Callable[[], bool],
        on_reset: Callable[[], None] | None = None,
        recorder: Recorder | None = None,
    ) -> None:
        self.env, self.wants_images, self.on_reset, self.recorder = env, wants_images, on_reset, recorder

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        if self.on_reset is not None:
            self.on_reset()
        obs, info = self.env.reset(seed=seed) if options is None else self.env.reset(seed=seed, options=options)
        if self.recorder is not None:
            self.recorder(self.env, obs)
        return obs, info

    def step(self, action) -> tuple[dict, float, bool, bool, dict]:
        if hasattr(self.unwrapped, "request_images") and (self.recorder is not None or self.wants_images()):
            self.unwrapped.request_images()
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.recorder is not None:
            self.recorder(self.env, obs)
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        self.env.close()


def steering_noise(noise_space) -> Callable[[np.ndarray], torch.Tensor]:
    """``ChunkedEnv``'s ``to_noise`` for a steering action w (noise_space.dim,): the decoder's (1, chunk, dim) noise."""
    return lambda w: noise_space.to_noise(torch.as_tensor(np.asarray(w), dtype=torch.float32)[None])


@dataclass
class Transition:
    """One collected env step (a whole chunk for a ``ChunkedEnv``).

    Args:
        obs: Env observation the action was chosen at.
        action: The action as the learner sees it (stored in the buffer).
        next_obs: Env observation after the step.
        rewards: Per-env-step rewards (one for a flat env).
        terminated: The episode ended in a terminal state.
        truncated: The episode was cut by a time limit.
        info: The env's last info.
        first: ``obs`` is its episode's first observation.
    """

    obs: Any
    action: np.ndarray
    next_obs: Any
    rewards: list[float]
    terminated: bool
    truncated: bool
    info: dict
    first: bool

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated

    @property
    def env_steps(self) -> int:
        return len(self.rewards)


# What the buffer stores for a transition: (reward, discount, extras or None).
StoreFn = Callable[[Transition], tuple[float, float, dict | None]]


def discounted(gamma: float) -> StoreFn:
    """The plain store: the (chunk) return sum_i gamma**i r_i and discount gamma**k, no extras."""

    def store(t: Transition) -> tuple[float, float, dict | None]:
        return (*chunk_return(t.rewards, gamma), None)

    return store


@dataclass
class Counters:
    """What a collector has done so far (drivers save and restore them with checkpoints)."""

    env_step: int = 0
    transitions: int = 0
    updates: int = 0


@dataclass
class _CollectorBase:
    """What ``Collector`` and ``VectorCollector`` share: their fields, when they learn, storing and updating.

    Args:
        env: The env (``Collector``: a gymnasium-style env, a ``ChunkedEnv`` for DSRL; ``VectorCollector``: a pool).
        buffer: Receives the transitions; its spec picks what is stored and what the learner reads.
        schedule: Batch size, utd, warm-up (and the discount of the default ``store``).
        warmup: (obs, episode_start) -> action, the warm-up (or learner-less) behaviour.
        learner: The learner (``act``, ``update``, ``device``), or None.
        store: Transition -> (reward, discount, extras); default ``discounted(schedule.discount)``.
        prepare_batch: (batch, env_step) -> batch before each update (default: as sampled).
        bonus_active: env_step -> whether the update uses the exploration bonus (default: always).
        on_update: Called with each update's info (e.g. a divergence check).
        counters: The run's counters (restored ones on resume).
    """

    env: Any
    buffer: ReplayBuffer
    schedule: TrainConfig
    warmup: Callable[[Any, bool], np.ndarray]
    learner: Any = None
    store: StoreFn | None = None
    prepare_batch: Callable[[Batch, int], Batch] | None = None
    bonus_active: Callable[[int], bool] | None = None
    on_update: Callable[[dict], None] | None = None
    counters: Counters = field(default_factory=Counters)

    def __post_init__(self) -> None:
        self.info: dict[str, float] = {}  # the last update's
        if self.store is None:
            self.store = discounted(self.schedule.discount)

    @property
    def learning(self) -> bool:
        """Whether the warm-up is collected and a learner acts and updates."""
        return self.learner is not None and self.counters.env_step >= self.schedule.warmup_steps

    def _record(self, obs: Any, action: np.ndarray, result: tuple, first: bool) -> Transition:
        """Stores the transition of an env step's ``result`` (obs, reward, terminated, truncated, info), counts it."""
        next_obs, reward, terminated, truncated, info = result
        rewards = info["rewards"] if isinstance(info.get("rewards"), list) else [float(reward)]
        t = Transition(obs, action, next_obs, rewards, bool(terminated), bool(truncated), info, first)
        assert self.store is not None  # __post_init__ fills in the default
        stored, discount, extras = self.store(t)
        spec = self.buffer.spec
        self.buffer.add(spec.convert(t.obs), action, stored, discount, t.terminated, spec.convert(next_obs), extras)
        self.counters.env_step += t.env_steps
        self.counters.transitions += 1
        return t

    def _learn(self, env_step: int) -> dict[str, float]:
        """The ``schedule.utd`` updates one transition earned, at the run's env step ``env_step``."""
        for _ in range(self.schedule.utd):
            batch = self.buffer.sample(self.schedule.batch_size, self.learner.device)
            if self.prepare_batch is not None:
                batch = self.prepare_batch(batch, env_step)
            bonus = True if self.bonus_active is None else self.bonus_active(env_step)
            self.info = self.learner.update(batch, bonus=bonus)
            self.counters.updates += 1
            if self.on_update is not None:
                self.on_update(self.info)
        return self.info


@dataclass
class Collector(_CollectorBase):
    """Acts in one env, stores every transition and updates the learner: the body of every training loop.

    Before ``schedule.warmup_steps`` env steps (or always, without a learner)
    actions come from ``warmup``; then from ``learner.act`` on the observation
    ``buffer.spec`` describes. Each transition goes into ``buffer`` with what
    ``store`` returns; once the warm-up is collected, ``schedule.utd`` updates
    follow it, each on a sampled batch (passed through ``prepare_batch``) with
    the bonus switched by ``bonus_active``. Fields: see ``_CollectorBase``.
    """

    def __post_init__(self) -> None:
        super().__post_init__()
        self.obs: Any = None
        self.first = True
        self.episode_return = 0.0

    def reset(self, seed: int | None = None) -> dict:
        """Starts an episode; returns the reset info."""
        self.obs, info = self.env.reset(seed=seed)
        self.first, self.episode_return = True, 0.0
        return info

    def act(self) -> np.ndarray:
        """The action at the current observation (warm-up behaviour or the learner's sample)."""
        if not self.learning:
            return np.asarray(self.warmup(self.obs, self.first), dtype=np.float32)
        obs = self.buffer.spec.observation(self.obs, self.learner.device)
        return self.learner.act(obs)[0].cpu().numpy()

    def step(self) -> Transition:
        """One act-step-store cycle, then the updates it earns; returns the transition."""
        action = self.act()
        t = self._record(self.obs, action, self.env.step(action), self.first)
        self.episode_return += float(sum(t.rewards))
        self.obs, self.first = t.next_obs, False
        if self.learning:
            self.update()
        return t

    def update(self) -> dict[str, float]:
        """``schedule.utd`` learner updates on sampled batches; returns the last one's info."""
        return self._learn(self.counters.env_step)


EARN_MODES = ("stored", "started")


@dataclass
class VectorCollector(_CollectorBase):
    """``Collector`` over the N envs of a pool, in episode rounds: one batched act per step, updates while envs step.

    ``env`` is a pool with ``n``, ``reset(seeds, indices=...)``,
    ``step_async(actions, indices)`` and ``step_wait()``: a ``ChunkedEnvPool``
    (DSRL: one batched decode per query, whole chunks in the workers) or a
    ``tacex_dsrl.vector.EnvPool`` (exploration: one env step per worker).

    A round starts every env's episode (``reset_round``, or ``reset`` for some
    of them); each ``step`` picks the actions of the envs still in their
    episode (one batched ``learner.act``, or the warm-up behaviour env by env
    in index order), starts them (``step_async``), runs the due learner updates
    while they step, then stores the transitions in env-index order;
    ``end_round`` ends the round (running what updates are still due), so a
    checkpoint after it holds none pending. An env whose episode ends early
    waits for the round's end.

    Updates keep ``Collector``'s ratio, ``schedule.utd`` per transition once
    the warm-up is collected; ``earn`` says which ones a step runs:

    - ``"stored"`` (DSRL): every transition stored from the one that completes
      the warm-up on earns ``utd`` updates, which run while the next step's
      envs step (or at ``end_round``): they sample a buffer that holds it.
    - ``"started"`` (exploration): a step started with the warm-up collected
      (and something in the buffer) earns ``utd`` updates per env it steps,
      run while those envs step: they sample the buffer as it was before the
      step, one step behind the serial loop, and none is left for the round's end.

    With ``reorder_rounds``, ``end_round`` reorders the round's block of the
    buffer env by env, so the buffer reads as the round's episodes stored one
    after the other (what exploration's log and per-episode metrics expect).
    Other fields: see ``_CollectorBase``.
    """

    earn: str = "stored"
    reorder_rounds: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.earn not in EARN_MODES:
            raise ValueError(f"unknown earn mode {self.earn!r}; accepted: {', '.join(EARN_MODES)}")
        n = self.env.n
        self.obs: list[Any] = [None] * n
        self.first = [True] * n
        self.episode_return = [0.0] * n
        self.active: list[int] = []  # envs in an episode, in index order
        self._due: list[int] = []  # env step counts of the earned updates that have not run yet
        self._round: list[int] = []  # with reorder_rounds: the env of each transition stored in this round
        self._round_start = len(self.buffer)

    @property
    def learning(self) -> bool:
        """Whether the warm-up is collected and a learner acts and updates (``"started"``: on a non-empty buffer)."""
        return super().learning and (self.earn == "stored" or len(self.buffer) > 0)

    def reset(self, seeds: Sequence[int | None], indices: Sequence[int] | None = None) -> list[dict]:
        """Starts episodes in envs ``indices`` (all if None) with ``seeds``; returns their reset infos."""
        indices = list(range(self.env.n)) if indices is None else list(indices)
        results = self.env.reset(list(seeds), indices=indices)
        for i, (obs, _) in zip(indices, results, strict=True):
            self.obs[i], self.first[i], self.episode_return[i] = obs, True, 0.0
        self.active = sorted(set(self.active) | set(indices))
        return [info for _, info in results]

    def reset_round(self, seeds: Sequence[int | None] | None = None) -> list[dict]:
        """Ends the last round (``end_round``) and starts a new one: env i resets with ``seeds[i]``.

        Args:
            seeds: One seed per env; None: every env's own generator goes on.

        Returns:
            The reset infos, env by env.
        """
        if self.active:
            raise RuntimeError(f"envs {self.active} are still in their episodes; a round resets them all at once")
        self.end_round()
        return self.reset([None] * self.env.n if seeds is None else seeds)

    def act(self, indices: Sequence[int]) -> np.ndarray:
        """The actions (K, action_dim) of envs ``indices`` at their current observations."""
        if not self.learning:
            return np.stack([np.asarray(self.warmup(self.obs[i], self.first[i]), dtype=np.float32) for i in indices])
        spec = self.buffer.spec
        batch = {k: np.stack([np.asarray(self.obs[i][k]) for i in indices]) for k in spec.modalities}
        return self.learner.act(spec.observation(batch, self.learner.device)).cpu().numpy()

    def step(self, limit: int | None = None) -> list[tuple[int, Transition, int]]:
        """One batched act-step-store cycle over the active envs (the first ``limit``), the due updates meanwhile.

        Args:
            limit: Step at most this many envs (a run's last step may need fewer than the active ones).

        Returns:
            (env index, transition, the run's env step count after it) per env stepped, in index order.
        """
        indices = self.active[:limit] if limit is not None else list(self.active)
        if not indices:
            raise RuntimeError("no env is in an episode: start a round with reset_round() first")
        if self.earn == "started" and self.learning:
            self._due += [self.counters.env_step] * len(indices)
        actions = self.act(indices)
        self.env.step_async(list(actions), indices)
        try:
            self.update_due()
        finally:
            results = self.env.step_wait()
        out = []
        for i, action, result in zip(indices, actions, results, strict=True):
            t = self._record(self.obs[i], action, result, self.first[i])
            self.episode_return[i] += float(sum(t.rewards))
            self.obs[i], self.first[i] = t.next_obs, False
            if self.reorder_rounds:
                self._round.append(i)
            if self.earn == "stored" and self.learning:
                self._due.append(self.counters.env_step)
            if t.done:
                self.active.remove(i)
            out.append((i, t, self.counters.env_step))
        return out

    def update_due(self) -> dict[str, float]:
        """Runs the updates earned that have not run yet; returns the last one's info."""
        due, self._due = self._due, []
        for env_step in due:
            self._learn(env_step)
        return self.info

    def end_round(self) -> None:
        """Ends every env's episode (those still running are cut) after running the due updates; idempotent."""
        self.update_due()
        self.active = []
        start, n = self._round_start, len(self._round)
        if n:
            if len(self.buffer) != start + n:
                raise RuntimeError("the buffer wrapped around or was written to outside the collector during a round")
            order = np.argsort(np.asarray(self._round), kind="stable")
            for values in self.buffer.fields.values():
                values[start : start + n] = values[start : start + n][order]
        self._round, self._round_start = [], len(self.buffer)


def uniform_actions(
    rng: np.random.Generator, action_dim: int, magnitude: float = 1.0
) -> Callable[[Any, bool], np.ndarray]:
    """A warm-up behaviour: uniform random actions in [-magnitude, magnitude]."""
    return lambda obs, first: (rng.uniform(-1.0, 1.0, action_dim) * magnitude).astype(np.float32)


@dataclass
class EpisodeStats:
    """One finished episode.

    Args:
        episode_return: Undiscounted sum of the env's rewards.
        steps: Env steps taken.
        success: The env's ``is_success`` at the end (False if it reports none).
        reset_info: The reset's info (e.g. LIBERO's ``init_state_id``).
        info: The last step's info.
    """

    episode_return: float
    steps: int
    success: bool
    reset_info: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)


def run_episode(env, act: Callable[[Any], Any], seed: int | None = None) -> EpisodeStats:
    """Runs one episode of ``act`` (observation -> action) from ``env.reset(seed=seed)``.

    Args:
        env: A gymnasium-style env (a ``ChunkedEnv``: one action per chunk).
        act: The policy.
        seed: Reset seed.
    """
    obs, reset_info = env.reset(seed=seed)
    total, steps, done, info = 0.0, 0, False, {}
    while not done:
        obs, reward, terminated, truncated, info = env.step(act(obs))
        steps += len(info["rewards"]) if isinstance(info.get("rewards"), list) else 1
        total += float(reward)
        done = terminated or truncated
    return EpisodeStats(total, steps, bool(info.get("is_success", False)), dict(reset_info), dict(info))


def evaluate(
    env, act: Callable[[Any], Any], episodes: int, seed: int, before_episode: Callable[[int], None] | None = None
) -> list[EpisodeStats]:
    """Runs ``episodes`` episodes; episode i resets with ``seed + i``.

    Args:
        env: The env.
        act: The policy (observation -> action), e.g. a learner's deterministic action.
        episodes: Number of episodes.
        seed: First reset seed.
        before_episode: Called with i before episode i starts (e.g. to attach a video recorder).
    """
    stats = []
    for i in range(episodes):
        if before_episode is not None:
            before_episode(i)
        stats.append(run_episode(env, act, seed + i))
    return stats


BatchPolicy = Callable[[list[Any], list[int]], Any]  # (observations, their episode indices) -> K actions


def evaluate_pool(env: ChunkedEnvPool, act: BatchPolicy, episodes: int, seed: int) -> list[EpisodeStats]:
    """``evaluate`` over the N envs of a ``ChunkedEnvPool``: rounds of N episodes, one batched action per query.

    Episode i resets with ``seed + i``, as in ``evaluate``; in a round env j runs
    episode ``round * N + j``, and an env whose episode ends early waits for the
    round to end. Given a policy whose action for an episode depends only on
    that episode (its observation, and an RNG of its own: ``episode_generator``),
    the statistics are those ``evaluate`` gives, in episode order.

    Args:
        env: The pool's chunked envs.
        act: (observations, episode indices) -> their K actions (what ``env.step_async`` takes).
        episodes: Number of episodes.
        seed: First reset seed.
    """
    stats: list[EpisodeStats] = []
    for start in range(0, episodes, env.n):
        round_episodes = list(range(start, min(start + env.n, episodes)))
        envs = list(range(len(round_episodes)))
        resets = env.reset([seed + e for e in round_episodes], envs)
        obs = [o for o, _ in resets]
        totals, steps = [0.0] * len(envs), [0] * len(envs)
        infos: list[dict] = [{} for _ in envs]
        active = envs
        while active:
            results = env.step(act([obs[j] for j in active], [round_episodes[j] for j in active]), active)
            for j, (next_obs, reward, _, _, info) in zip(active, results, strict=True):
                obs[j], infos[j] = next_obs, info
                steps[j] += len(info["rewards"]) if isinstance(info.get("rewards"), list) else 1
                totals[j] += float(reward)
            active = [j for j, r in zip(active, results, strict=True) if not (r[2] or r[3])]
        for j in envs:
            success = bool(infos[j].get("is_success", False))
            stats.append(EpisodeStats(totals[j], steps[j], success, dict(resets[j][1]), dict(infos[j])))
    return stats


def episode_generator(seed: int, episode: int) -> torch.Generator:
    """A torch RNG of episode ``episode`` of an evaluation seeded ``seed`` (the same whatever else runs beside it).

    Args:
        seed: The evaluation seed.
        episode: The episode index.
    """
    state = np.random.SeedSequence([seed, episode]).generate_state(2, np.uint32)
    return torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1]))


def success_rate(stats: list[EpisodeStats]) -> float:
    """Fraction of successful episodes."""
    return float(np.mean([s.success for s in stats])) if stats else float("nan")


def mean_return(stats: list[EpisodeStats]) -> float:
    """Mean undiscounted episode return."""
    return float(np.mean([s.episode_return for s in stats])) if stats else float("nan")
