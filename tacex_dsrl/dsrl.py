"""The online diffusion-steering (DSRL) training loop.

Every ``query_frequency`` env steps the steering learner reads the learner
observation s (64x64 agent view, proprio state, tactile map for tactile
variants) and picks the noise w; the frozen decoder turns (observation, w)
into an action chunk; its first ``query_frequency`` actions run; the chunk
transition (s, w, r, s') is stored with discount gamma**k. After the warm-up
(counted in env steps) each transition is followed by ``utd`` updates.

This module knows neither the task nor the VLA: it takes a gymnasium env
(dict observations with ``image``, ``state`` and, for tactile variants,
``tactile``; ``env.unwrapped.request_images()`` asks for fresh images on the
next step), a decoder with ``decode(observation, noise)``, a noise space with
``dim`` and ``to_noise(w)``, and a variant (``DSRLVariant``) that builds the
learner and shapes rewards.

With ``DSRLConfig.num_envs`` N > 1 the env is an ``EnvPool`` of N
``ChunkRunner`` workers: the N queries of a step are decoded in one batched
call, the chunks run in the workers while the learner runs its updates, and
training goes in episode rounds (N episodes start together; an env whose
episode ends early waits for the round), so every checkpoint, taken at a round
end, has all envs between episodes and a resumed N-env run repeats its
uninterrupted twin.

Checkpoints are taken at episode boundaries, so a resumed run restarts from
an env reset with the seed the uninterrupted run would use, and reproduces
it: every random stream (torch, the warm-up sampler, the replay sampler) is
saved. What can still differ is floating-point summation order in parallel
CPU/GPU kernels; with ``torch.use_deterministic_algorithms`` and one thread
the runs here matched exactly. The episode reset seeds, the warm-up sampler
and the replay sampler draw from independent streams of the run seed
(``SeedSequence(seed).spawn``), so no two of them share random numbers.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from tacex_dsrl.checkpoint import (
    atomic_write,
    latest_checkpoint,
    load_tensors,
    manifest,
    manifest_problem,
    read_metadata,
    save_tensors,
)
from tacex_dsrl.config import LearnerConfig
from tacex_dsrl.errors import UserError
from tacex_dsrl.learner import SACLearner
from tacex_dsrl.replay import ReplayBuffer, chunk_return
from tacex_dsrl.rollout import (
    ChunkedEnv,
    ChunkedEnvPool,
    Collector,
    Counters,
    Transition,
    VectorCollector,
    episode_generator,
    evaluate,
    evaluate_pool,
    stack_observations,
    steering_noise,
    success_rate,
)
from tacex_dsrl.summary import final_return, normalized_auc, success_stderr
from tacex_dsrl.types import Batch, Observation, ObservationSpec

CHECKPOINT_FILES = ("learner.safetensors", "replay.safetensors", "rng.safetensors")
SEED_STREAMS = ("env", "noise", "replay")  # the order SeedSequence(seed).spawn gives them out
TRAIN_SEEDS = 1_000_000_000  # training episodes reset with seeds below this, evaluation episodes above


class TrainingDiverged(RuntimeError):
    """A loss became NaN or Inf; the last good checkpoint is left in place."""


class DSRLVariant(Protocol):
    """What the loop needs from a steering method (see ``policies.dsrl``)."""

    name: str

    def spec(self, image_size: int, state_dim: int, tactile_shape: tuple[int, int, int] | None) -> ObservationSpec: ...

    def make_learner(self, spec: ObservationSpec, action_dim: int, cfg: LearnerConfig, device: str) -> SACLearner: ...

    def intrinsic_reward(self, tactile_peak: np.ndarray | None) -> float: ...

    def prepare_batch(self, batch: Batch, learner: SACLearner, env_step: int) -> Batch: ...

    def bonus_active(self, env_step: int) -> bool: ...


@dataclass(frozen=True)
class DSRLConfig:
    """The run schedule (the learner's own schedule is ``LearnerConfig.train``).

    Args:
        total_env_steps: Environment steps to train for (paper: 5e5 to 1e6).
        eval_every: Env steps between evaluations.
        eval_episodes: Episodes per evaluation (deterministic steering); 0 turns evaluation off.
        checkpoint_every: Env steps between checkpoints (taken at the next episode end).
        replay_capacity: Chunk transitions kept.
        image_size: Side of the learner's image (paper: 64).
        seed: Run seed: network init and SAC sampling (torch); episode seeds and the warm-up and replay samplers
            each draw from their own stream of it (``seed_stream``).
        device: Torch device of the learner.
        eval_seed: First reset seed of the evaluation episodes (fixed across evaluations).
        num_envs: Envs stepped in parallel (an ``EnvPool`` of this many workers when > 1), in episode rounds:
            training episodes ``k * num_envs + j`` run together, env j running the j-th; evaluations run
            ``num_envs`` episodes at a time.
    """

    total_env_steps: int = 500_000
    eval_every: int = 10_000
    eval_episodes: int = 10
    checkpoint_every: int = 10_000
    replay_capacity: int = 100_000
    image_size: int = 64
    seed: int = 0
    device: str = "cpu"
    eval_seed: int = 2_000_000_000  # above the training episode seeds, all below TRAIN_SEEDS
    num_envs: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.num_envs, int) or self.num_envs < 1:
            raise UserError(f"--num-envs must be an integer >= 1 (envs stepped in parallel), got {self.num_envs!r}")
        counts = {
            "total_env_steps": self.total_env_steps,
            "eval_every": self.eval_every,
            "checkpoint_every": self.checkpoint_every,
            "replay_capacity": self.replay_capacity,
            "image_size": self.image_size,
        }
        bad = {k: v for k, v in counts.items() if v < 1}
        if self.eval_episodes < 0:
            bad["eval_episodes"] = self.eval_episodes
        if bad:
            got = ", ".join(f"{k}={v}" for k, v in bad.items())
            raise UserError(
                f"a DSRL schedule's total_env_steps, eval_every, checkpoint_every, replay_capacity and "
                f"image_size must be >= 1 and eval_episodes >= 0 (0 turns evaluation off); got {got}"
            )


@dataclass
class RunState(Counters):
    """Counters of a run (env steps, transitions, updates as the collector counts them), saved with every checkpoint."""

    episode: int = 0
    next_eval: int = 0
    next_checkpoint: int = 0
    evals: list[dict] = field(default_factory=list)
    base: dict | None = None


def seed_stream(seed: int, purpose: str) -> np.random.SeedSequence:
    """The run seed's independent stream for one purpose, so that no two consumers share random numbers.

    Args:
        seed: The run seed.
        purpose: ``"env"`` (episode reset seeds), ``"noise"`` (warm-up noise sampler) or ``"replay"`` (replay sampler).
    """
    return np.random.SeedSequence(seed).spawn(len(SEED_STREAMS))[SEED_STREAMS.index(purpose)]


def episode_seed(seed: int, episode: int) -> int:
    """Reset seed of training episode ``episode``: the ``episode``-th child of the env stream, below ``TRAIN_SEEDS``.

    Stateless, so a resumed run resets its next episode as the uninterrupted run does.

    Args:
        seed: The run seed.
        episode: Index of the training episode.
    """
    env = seed_stream(seed, "env")
    child = np.random.SeedSequence(env.entropy, spawn_key=(*env.spawn_key, episode))  # == env.spawn(episode + 1)[-1]
    return int(np.random.default_rng(child).integers(TRAIN_SEEDS))


def evaluate_base(env, decoder, noise_space, episodes: int, seed: int, query_frequency: int) -> dict:
    """Success rate of the unsteered base policy: i.i.d. standard Gaussian noise per chunk.

    One env draws all episodes' noise from one generator seeded ``seed``; an
    ``EnvPool`` (episodes run N at a time) gives each episode its own
    (``rollout.episode_generator``).

    Args:
        env: The env, or an ``EnvPool`` of ``ChunkRunner`` envs.
        decoder: The frozen VLA.
        noise_space: Gives the noise shape.
        episodes: Number of episodes; episode i resets with seed + i, as in ``evaluate_steering``.
        seed: First reset seed.
        query_frequency: Actions executed per chunk.
    """
    if is_pool(env):
        shape = noise_space.noise_shape

        def per_episode(observations: list, indices: list[int]) -> torch.Tensor:
            return torch.cat([torch.randn(1, *shape, generator=generators[i]) for i in indices])

        generators = [episode_generator(seed, i) for i in range(episodes)]
        stats = evaluate_pool(ChunkedEnvPool(env, decoder, query_frequency), per_episode, episodes, seed)
        return _rate(stats, episodes)
    generator = torch.Generator().manual_seed(seed)
    gaussian = lambda obs: torch.randn(1, *noise_space.noise_shape, generator=generator)  # noqa: E731
    return _success_rate(ChunkedEnv(env, decoder, query_frequency), gaussian, episodes, seed)


class SteeringLearner(Protocol):
    """What ``evaluate_steering`` reads of a learner (SAC's and PPO's both have it)."""

    @property
    def device(self) -> torch.device: ...

    def act(self, obs: Observation, deterministic: bool = False) -> torch.Tensor: ...


def evaluate_steering(
    env,
    decoder,
    noise_space,
    learner: SteeringLearner,
    spec: ObservationSpec,
    episodes: int,
    seed: int,
    query_frequency: int,
) -> dict:
    """Success rate of deterministic steering over ``episodes`` episodes.

    Args:
        env: The env, or an ``EnvPool`` of ``ChunkRunner`` envs (episodes N at a time, one batched act per query).
        decoder: The frozen VLA.
        noise_space: The steering action space.
        learner: Its actor's mean picks w.
        spec: The learner's modalities.
        episodes: Number of episodes; episode i resets with seed + i.
        seed: First reset seed.
        query_frequency: Actions executed per chunk.
    """

    def steer(obs: dict) -> torch.Tensor:
        return noise_space.to_noise(learner.act(spec.observation(obs, learner.device), deterministic=True).cpu())

    if is_pool(env):
        batched = lambda observations, indices: steer(stack_observations(observations))  # noqa: E731
        return _rate(evaluate_pool(ChunkedEnvPool(env, decoder, query_frequency), batched, episodes, seed), episodes)
    return _success_rate(ChunkedEnv(env, decoder, query_frequency), steer, episodes, seed)


def is_pool(env) -> bool:
    """Whether ``env`` is an ``EnvPool`` (N envs in workers) rather than one env."""
    return hasattr(env, "call_async") and hasattr(env, "n")


def _success_rate(env: ChunkedEnv, choose_noise, episodes: int, seed: int) -> dict:
    return _rate(evaluate(env, choose_noise, episodes, seed), episodes)


def _rate(stats, episodes: int) -> dict:
    wins = sum(s.success for s in stats)
    return {"success_rate": success_rate(stats), "success_stderr": success_stderr(wins, episodes), "episodes": episodes}


class RunDir:
    """Files of one run: config, metrics, TensorBoard events, checkpoints.

    Args:
        path: The run directory.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.ckpts = self.path / "checkpoints"
        self.metrics = self.path / "metrics.jsonl"

    def latest(self) -> Path | None:
        """The checkpoint directory ``latest.json`` names (the newest complete one), if there is a pointer.

        Raises:
            UserError: ``latest.json`` is malformed or names anything but a directory inside ``checkpoints/``.
        """
        return latest_checkpoint(self.ckpts)

    def complete(self) -> list[Path]:
        """Checkpoint directories whose ``state.json`` (written last) exists, newest first."""
        if not self.ckpts.is_dir():
            return []
        return sorted((p for p in self.ckpts.glob("step_*") if (p / "state.json").is_file()), reverse=True)

    def resume_point(self, warn: bool = True) -> Path | None:
        """The newest checkpoint whose files match the sizes and SHA-256s its ``state.json`` records.

        Tries the one ``latest.json`` names, then the older complete ones, newest first.

        Args:
            warn: Warn (``RuntimeWarning``, one line) when a newer checkpoint fails its check and an older one is used.

        Raises:
            UserError: A pointer exists but no checkpoint passes its check, or the pointer is bad.
        """
        latest = self.latest()
        if latest is None:
            return None
        problems: list[str] = []
        for ckpt in [latest, *(p for p in self.complete() if p.name < latest.name)]:
            problem = checkpoint_problem(ckpt)
            if problem is None:
                if problems and warn:
                    warnings.warn(
                        f"{'; '.join(problems)}; resuming from the older checkpoint {ckpt} instead",
                        RuntimeWarning,
                        stacklevel=2,
                    )
                return ckpt
            problems.append(problem)
        raise UserError(
            f"no checkpoint in {self.ckpts} can be resumed ({'; '.join(problems)}); "
            "restore one of them or start a new run"
        )

    def new_checkpoint(self, env_step: int) -> Path:
        """An empty directory for the checkpoint at ``env_step`` (a partial one left by a kill is cleared)."""
        target = self.ckpts / f"step_{env_step:09d}"
        if target.exists():
            shutil.rmtree(target)
        target.mkdir(parents=True)
        return target

    def commit_checkpoint(self, target: Path, state: RunState, files: tuple[str, ...]) -> Path:
        """Completes a checkpoint whose ``files`` are written: ``state.json`` last, then ``latest.json``, then pruning.

        ``state.json`` records ``state``'s fields and each file's size and SHA-256; ``latest.json``
        is switched atomically, so a kill at any moment leaves it naming a complete checkpoint.
        The newest older complete checkpoint is kept (``resume_point`` falls back to it); all
        others are deleted.

        Args:
            target: The directory ``new_checkpoint`` gave.
            state: The run counters.
            files: The files written into ``target``.
        """
        record = {**dataclasses.asdict(state), "files": manifest(target, files)}
        atomic_write(target / "state.json", lambda tmp: Path(tmp).write_text(json.dumps(record)))
        pointer = {"checkpoint": target.name}
        atomic_write(self.ckpts / "latest.json", lambda tmp: Path(tmp).write_text(json.dumps(pointer)))
        keep = {target.name, *[p.name for p in self.complete() if p.name < target.name][:1]}
        for old in self.ckpts.glob("step_*"):
            if old.is_dir() and old.name not in keep:
                shutil.rmtree(old)
        return target

    def log(self, record: dict) -> None:
        """Appends one JSON line to metrics.jsonl."""
        with open(self.metrics, "a") as f:
            f.write(json.dumps(record) + "\n")

    def truncate_metrics(self, env_step: int) -> None:
        """Drops metric lines written after ``env_step`` (the run resumes from there)."""
        if not self.metrics.is_file():
            return
        keep = [line for line in self.metrics.read_text().splitlines() if json.loads(line)["env_step"] <= env_step]
        atomic_write(self.metrics, lambda tmp: Path(tmp).write_text("".join(line + "\n" for line in keep)))


def checkpoint_problem(ckpt: Path) -> str | None:
    """Why checkpoint ``ckpt`` cannot be loaded (a file changed, cut short or missing), or None if it can.

    Checks the sizes and SHA-256s its ``state.json`` records; a checkpoint written
    before they were recorded gets the safetensors completeness check only.

    Args:
        ckpt: A checkpoint directory.
    """
    try:
        recorded = json.loads((ckpt / "state.json").read_text()).get("files")
    except (OSError, ValueError, AttributeError):
        return f"{ckpt / 'state.json'} is missing or not a JSON object"
    if recorded is not None:
        return manifest_problem(ckpt, recorded)
    try:
        for path in sorted(ckpt.glob("*.safetensors")):
            read_metadata(path)
    except UserError as err:
        return str(err)
    return None


def save_checkpoint(
    run: RunDir, learner: SACLearner, buffer: ReplayBuffer, state: RunState, rng: np.random.Generator
) -> Path:
    """Writes a checkpoint directory, then points ``latest.json`` at it atomically.

    ``state.json``, written last, records each file's size and SHA-256. A kill at
    any moment leaves ``latest.json`` naming a complete checkpoint. The newest
    older complete checkpoint is kept (``RunDir.resume_point`` falls back to it
    if a file of the new one is corrupted later); all others are deleted.

    Args:
        run: The run directory.
        learner: Networks, optimizers, alpha/lambda.
        buffer: The replay buffer (with its sampler state).
        state: Run counters.
        rng: The warm-up sampler.
    """
    target = run.new_checkpoint(state.env_step)
    learner.save(target / "learner.safetensors")
    buffer.save(target / "replay.safetensors")
    rngs = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        rngs["cuda"] = torch.cuda.get_rng_state()
    save_tensors(target / "rng.safetensors", rngs, {"numpy": rng.bit_generator.state})
    return run.commit_checkpoint(target, state, CHECKPOINT_FILES)


def load_checkpoint(ckpt: Path, learner: SACLearner, rng: np.random.Generator) -> tuple[ReplayBuffer, RunState]:
    """Restores learner, RNG streams and counters; returns (buffer, state).

    Args:
        ckpt: A checkpoint directory written by ``save_checkpoint`` (``RunDir.resume_point`` picks a verified one).
        learner: A learner built with the run's config.
        rng: The warm-up sampler to restore.
    """
    learner.load(ckpt / "learner.safetensors")
    buffer = ReplayBuffer.load(ckpt / "replay.safetensors")
    rngs, meta = load_tensors(ckpt / "rng.safetensors")
    torch.set_rng_state(rngs["torch"])
    if "cuda" in rngs and torch.cuda.is_available():
        torch.cuda.set_rng_state(rngs["cuda"])
    rng.bit_generator.state = meta["numpy"]
    record = json.loads((ckpt / "state.json").read_text())
    record.pop("files", None)
    return buffer, RunState(**record)


def check_finite(info: dict[str, float], env_step: int, run: RunDir) -> None:
    """Raises TrainingDiverged if any logged loss is NaN or Inf."""
    bad = {k: v for k, v in info.items() if k.startswith("losses/") and not math.isfinite(v)}
    if bad:
        latest = run.latest()
        where = f"the last good checkpoint is {latest}" if latest else "no checkpoint was written yet"
        key, value = next(iter(bad.items()))
        raise TrainingDiverged(f"{key} became {value} at env step {env_step}; training stopped and {where}")


def train_dsrl(
    env,
    decoder,
    noise_space,
    variant: DSRLVariant,
    learner_cfg: LearnerConfig,
    cfg: DSRLConfig,
    run_dir: str | Path,
    resume: bool | Path = False,
    progress: bool = True,
) -> tuple[SACLearner, RunState]:
    """Runs (or resumes) online diffusion steering; returns the learner and final counters.

    Args:
        env: The task env (see the module docstring); with ``cfg.num_envs`` N > 1 an ``EnvPool`` of N
            ``rollout.ChunkRunner`` envs (the caller closes it).
        decoder: The frozen VLA (batched ``decode`` for N > 1).
        noise_space: Steering action space (``dim``, ``to_noise``, ``magnitude``).
        variant: The steering method.
        learner_cfg: Learner configuration (paper defaults).
        cfg: Run schedule.
        run_dir: Where metrics, TensorBoard events and checkpoints go.
        resume: True: continue from the run directory's newest checkpoint that passes its check
            (a warning names any newer one that fails it); a checkpoint directory: continue from it
            (one ``RunDir.resume_point`` returned, so its files are not hashed twice).
        progress: Show a progress bar.

    Raises:
        TrainingDiverged: A loss became NaN or Inf.
        UserError: ``resume`` and no checkpoint of the run passes its check, or ``env`` is not what
            ``cfg.num_envs`` asks for.
    """
    from torch.utils.tensorboard import SummaryWriter
    from tqdm import tqdm

    run, tcfg = RunDir(run_dir), learner_cfg.train
    pooled = cfg.num_envs > 1
    if pooled != is_pool(env) or (pooled and env.n != cfg.num_envs):
        got = f"an EnvPool of {env.n}" if is_pool(env) else "one env"
        raise UserError(f"train_dsrl with num_envs={cfg.num_envs} needs {_env_kind(cfg.num_envs)}, got {got}")
    run.path.mkdir(parents=True, exist_ok=True)
    if pooled:  # only the shapes are read
        obs0 = env.reset([episode_seed(cfg.seed, 0)], indices=[0])[0][0]
    else:
        obs0, _ = env.reset(seed=episode_seed(cfg.seed, 0))
    tactile_shape = tuple(obs0["tactile"].shape) if "tactile" in obs0 else None
    spec = variant.spec(cfg.image_size, int(np.asarray(obs0["state"]).shape[0]), tactile_shape)
    torch.manual_seed(cfg.seed)
    learner = variant.make_learner(spec, noise_space.dim, learner_cfg, cfg.device)
    rng = np.random.default_rng(seed_stream(cfg.seed, "noise"))
    replay_seed = int(seed_stream(cfg.seed, "replay").generate_state(1, np.uint64)[0])
    buffer = ReplayBuffer(spec, noise_space.dim, cfg.replay_capacity, seed=replay_seed)
    state = RunState(next_checkpoint=cfg.checkpoint_every)
    ckpt = Path(resume) if isinstance(resume, (str, Path)) else run.resume_point() if resume else None
    if ckpt is not None:
        buffer, state = load_checkpoint(ckpt, learner, rng)
        run.truncate_metrics(state.env_step)
    if cfg.eval_episodes and state.base is None:
        state.base = evaluate_base(env, decoder, noise_space, cfg.eval_episodes, cfg.eval_seed, tcfg.query_frequency)
        run.log({**state.base, "env_step": 0, "kind": "base"})
    collect: dict[str, Any] = dict(
        buffer=buffer,
        schedule=tcfg,
        warmup=lambda obs, first: (noise_space.magnitude * np.tanh(rng.standard_normal(noise_space.dim))).astype(
            np.float32
        ),
        learner=learner,
        store=lambda t: _chunk_store(t, variant, tcfg.discount),
        prepare_batch=lambda batch, step: variant.prepare_batch(batch, learner, step),
        bonus_active=variant.bonus_active,
        on_update=lambda info: check_finite(info, state.env_step, run),
        counters=state,
    )
    to_noise = steering_noise(noise_space)
    collector: Collector | VectorCollector
    if pooled:
        pool = ChunkedEnvPool(env, decoder, tcfg.query_frequency, to_noise)
        collector = VectorCollector(pool, **collect, earn="stored")  # updates run while the next chunks do
    else:
        collector = Collector(ChunkedEnv(env, decoder, tcfg.query_frequency, to_noise), **collect)
    writer = SummaryWriter(str(run.path / "tensorboard"), purge_step=state.env_step if ckpt else None)
    bar = tqdm(total=cfg.total_env_steps, initial=state.env_step, disable=not progress, unit="step", dynamic_ncols=True)
    start, start_step = time.perf_counter(), state.env_step

    def evaluate_if_due() -> None:
        if cfg.eval_episodes and state.env_step >= state.next_eval:
            state.next_eval += cfg.eval_every
            evaluate_once(env, decoder, noise_space, learner, spec, cfg, tcfg.query_frequency, state, run, writer)

    # An evaluation that falls due at an episode end runs before that episode's checkpoint, so the checkpoint
    # holds it and a resumed run never evaluates (and logs) the same step twice.
    evaluate_if_due()
    while state.env_step < cfg.total_env_steps:
        if isinstance(collector, VectorCollector):
            for record in train_round(collector, state, cfg, writer, bar):
                run.log(record)
        else:
            ep_return, ep_success = train_episode(collector, state, cfg, writer, bar)
            run.log(
                {
                    "kind": "episode",
                    "env_step": state.env_step,
                    "episode": state.episode,
                    "return": ep_return,
                    "is_success": ep_success,
                }
            )
        last = state.evals[-1]["success_rate"] if state.evals else float("nan")
        bar.set_postfix(
            steps_per_s=f"{(state.env_step - start_step) / (time.perf_counter() - start):.1f}", success=f"{last:.2f}"
        )
        if state.env_step < cfg.total_env_steps:
            evaluate_if_due()
        if state.env_step >= state.next_checkpoint:
            state.next_checkpoint = state.env_step + cfg.checkpoint_every
            save_checkpoint(run, learner, buffer, state, rng)
    bar.close()
    if cfg.eval_episodes:
        evaluate_once(env, decoder, noise_space, learner, spec, cfg, tcfg.query_frequency, state, run, writer)
    writer.close()
    save_checkpoint(run, learner, buffer, state, rng)
    return learner, state


def evaluate_once(
    env,
    decoder,
    noise_space,
    learner,
    spec,
    cfg: DSRLConfig,
    query_frequency: int,
    state: RunState,
    run: RunDir,
    writer,
) -> None:
    """Evaluates deterministic steering now and logs it, unless the run was already evaluated at this env step.

    A resumed finished run, or one extended past its old ``total_env_steps``, was
    evaluated at its last step already; evaluating again would log the same point twice.
    """
    if state.evals and state.evals[-1]["env_step"] == state.env_step:
        return
    record = evaluate_steering(
        env, decoder, noise_space, learner, spec, cfg.eval_episodes, cfg.eval_seed, query_frequency
    )
    record.update(env_step=state.env_step, kind="eval")
    state.evals.append(record)
    run.log(record)
    writer.add_scalar("eval/success_rate", record["success_rate"], state.env_step)


def _chunk_store(t: Transition, variant: DSRLVariant, gamma: float) -> tuple[float, float, None]:
    """A chunk transition's reward (discounted chunk return plus the variant's intrinsic reward) and gamma**k."""
    reward, discount = chunk_return(t.rewards, gamma)
    return reward + variant.intrinsic_reward(t.info.get("tactile_peak")), discount, None


def _log_updates(writer, info: dict[str, float], updates_before: int, state: RunState) -> None:
    """Writes the last update's scalars at the run's env step if updates ran since ``updates_before``."""
    if state.updates > updates_before:
        for key, value in info.items():
            writer.add_scalar(key, value, state.env_step)


def train_episode(collector: Collector, state: RunState, cfg: DSRLConfig, writer, bar) -> tuple[float, bool]:
    """One training episode of chunk transitions through the collector. Returns (return, success).

    The episode is cut short (without a terminal flag) once the run's
    ``total_env_steps`` are reached.
    """
    collector.reset(seed=episode_seed(cfg.seed, state.episode))
    info: dict = {}
    while state.env_step < cfg.total_env_steps:
        updates = state.updates
        t = collector.step()
        bar.update(t.env_steps)
        info = t.info
        _log_updates(writer, collector.info, updates, state)
        if t.done:
            break
    state.episode += 1
    return collector.episode_return, bool(info.get("is_success", False))


def train_round(collector: VectorCollector, state: RunState, cfg: DSRLConfig, writer, bar) -> list[dict]:
    """One round of N training episodes: env j runs episode ``state.episode + j``; all of them end before it returns.

    An env whose episode ends early waits for the others; the episodes still
    running are cut short (without a terminal flag) once the run's
    ``total_env_steps`` are reached. The updates the round's transitions earned
    all run before it returns, so a checkpoint after it holds none pending.

    Returns:
        The episodes' ``metrics.jsonl`` records (``env_step``: the run's env steps when it ended;
        ``episode``: its number, counted from 1; ``env``: j), in the order they ended.
    """
    n = collector.env.n
    collector.reset_round([episode_seed(cfg.seed, state.episode + j) for j in range(n)])
    infos: list[dict] = [{} for _ in range(n)]
    ended: list[tuple[int, int]] = []  # (env, env_step at its end)
    while collector.active and state.env_step < cfg.total_env_steps:
        updates = state.updates
        for j, t, env_step in collector.step():
            bar.update(t.env_steps)
            infos[j] = t.info
            if t.done:
                ended.append((j, env_step))
        _log_updates(writer, collector.info, updates, state)
    ended += [(j, state.env_step) for j in collector.active]  # cut at total_env_steps
    updates = state.updates
    collector.end_round()
    _log_updates(writer, collector.info, updates, state)
    records = [
        {
            "kind": "episode",
            "env_step": env_step,
            "episode": state.episode + j + 1,
            "env": j,
            "return": collector.episode_return[j],
            "is_success": bool(infos[j].get("is_success", False)),
        }
        for j, env_step in ended
    ]
    state.episode += n
    return records


def _env_kind(num_envs: int) -> str:
    return "one env" if num_envs == 1 else f"an EnvPool of {num_envs} ChunkRunner envs"


def run_summary(state: RunState, total_env_steps: int) -> dict:
    """The paper's per-run figures from the evaluation curve.

    Args:
        state: Final run counters with the evaluation history.
        total_env_steps: The run's horizon.
    """
    steps = [e["env_step"] for e in state.evals]
    rates = [e["success_rate"] for e in state.evals]
    return {
        "final_return": final_return(steps, rates, total_env_steps) if steps else None,
        "normalized_auc": normalized_auc(steps, rates, total_env_steps) if steps else None,
        "final_success_rate": rates[-1] if rates else None,
        "base_success_rate": state.base["success_rate"] if state.base else None,
        "env_steps": state.env_step,
        "gradient_steps": state.updates,
        "evals": state.evals,
    }
