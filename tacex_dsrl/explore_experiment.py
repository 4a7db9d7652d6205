"""The section 4.1 experiment's pieces: variants, presets, one run on a given env, metrics, summary.

Layout under an output root::

    <root>/<scene>/<variant>/seed<k>/buffer.safetensors   frozen exploration data
                                     explore.json          metrics of the run
                                     offline.json          offline evaluations
    <root>/summary.json, <root>/table.md (the selection run last), <root>/<scene>_summary.json,
    <root>/<scene>_table.md, <root>/*.png

Variants are small typed values: `Curious` with the weights of eq. (4)
(``0,1,0``, ...), `RandomActions` (uniform random actions) and `DrQ` (DrQ
online on the task reward, the online baseline: it is evaluated, not trained
offline). `explore_run` and `offline_run` work on the envs they are given;
nothing here imports ``tasks`` (``app.explore`` builds the scenes' envs,
loops over the runs and owns the resume and overwrite rules). A run that is
stopped resumes from its ``checkpoint/``.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from tacex_dsrl import metrics
from tacex_dsrl.config import DynamicsConfig, EncoderConfig, LearnerConfig, SACConfig, TrainConfig, to_dict
from tacex_dsrl.errors import UserError
from tacex_dsrl.exploration import contact_diagnostics, evaluate_policy, make_buffer, run_exploration, spec_of
from tacex_dsrl.offline import FrozenBuffer, OfflineLog, relabel, train_offline
from tacex_dsrl.replay import ReplayBuffer
from tacex_dsrl.vector import MAX_ENVS, EnvPool, EnvView
from tacex_dsrl.weights import ModalityWeights, parse_weights

if TYPE_CHECKING:
    from tacex_dsrl.learner import DrQLearner, MaxInfoSACLearner, SACLearner

WEIGHT_VARIANTS = ("0,1,0", "1,1,0", "1,0,0", "0,0,1", "0,1,1", "1,1,1")  # paper's (w_v, w_iota, w_z)


@dataclass(frozen=True)
class Curious:
    """A reward-free explorer: MaxInfoSAC with the modality weights of eq. (4).

    Args:
        weights: (omega_v, omega_iota, omega_z); the variant's name is their ``"0,1,0"`` form.
    """

    weights: ModalityWeights
    reward = "none"  # exploration stores no task reward
    offline = True  # its buffer is relabelled and trained on offline

    def __post_init__(self) -> None:
        if not isinstance(self.weights, ModalityWeights) or not self.weights.any:
            raise UserError(f"a curious explorer needs non-zero ModalityWeights, got {self.weights!r}")

    @property
    def name(self) -> str:
        """The weights as ``--variants`` writes them, e.g. ``"0,1,0"``."""
        return str(self.weights)

    @property
    def images(self) -> bool:
        """Whether the learner reads the camera (a visual weight)."""
        return self.weights.visual > 0

    def make_learner(self, spec, action_dim: int, cfg: LearnerConfig) -> MaxInfoSACLearner:
        """MaxInfoSAC with these weights.

        Args:
            spec: Observation spec of the env.
            action_dim: Action size.
            cfg: Learner configuration.
        """
        from tacex_dsrl.learner import MaxInfoSACLearner

        return MaxInfoSACLearner(spec, action_dim, self.weights, cfg)


@dataclass(frozen=True)
class RandomActions:
    """Uniform random actions, no learner: the baseline every explorer is compared with."""

    name = "random"
    images = False  # nothing reads the camera, so the env never renders
    reward = "none"
    offline = True

    def make_learner(self, spec, action_dim: int, cfg: LearnerConfig) -> None:
        """No learner (the loop acts uniformly at random)."""
        return None


@dataclass(frozen=True)
class DrQ:
    """DrQ online on the task reward, the online baseline (evaluated, not trained offline)."""

    name = "drq"
    images = True
    reward = "task"
    offline = False

    def make_learner(self, spec, action_dim: int, cfg: LearnerConfig) -> DrQLearner:
        """DrQ with a trained encoder: its point is the encoder it trains on shifted images.

        Args:
            spec: Observation spec of the env.
            action_dim: Action size.
            cfg: Learner configuration (its encoder is unfrozen here).
        """
        from tacex_dsrl.learner import DrQLearner

        return DrQLearner(
            spec, action_dim, dataclasses.replace(cfg, encoder=dataclasses.replace(cfg.encoder, frozen=False))
        )


ExploreVariant = Curious | RandomActions | DrQ
VARIANTS: tuple[ExploreVariant, ...] = (*(Curious(parse_weights(w)) for w in WEIGHT_VARIANTS), RandomActions(), DrQ())
VARIANT_NAMES: tuple[str, ...] = tuple(v.name for v in VARIANTS)
BASELINES = ("random", "drq")


def as_variant(variant: str | ExploreVariant) -> ExploreVariant:
    """The variant a name stands for: ``random``, ``drq`` or any weights ``"w_v,w_iota,w_z"``.

    Args:
        variant: A name, or a variant (returned as it is).

    Raises:
        UserError: Malformed weights.
    """
    if isinstance(variant, (Curious, RandomActions, DrQ)):
        return variant
    by_name = {v.name: v for v in VARIANTS if not isinstance(v, Curious)}
    return by_name[variant] if variant in by_name else Curious(parse_weights(variant))


def check_variants(variants) -> tuple[str, ...]:
    """The variant names of an experiment, each one of `VARIANT_NAMES` (``"0,1.0,0"`` reads as ``"0,1,0"``).

    Args:
        variants: Names like ``"0,1,0"``, ``"random"``, ``"drq"``, or variants.

    Raises:
        UserError: On a name outside `VARIANT_NAMES`, with the accepted ones.
    """
    names = tuple(v.name if isinstance(v, (Curious, RandomActions, DrQ)) else _weights_name(v) for v in variants)
    bad = [n for n in names if n not in VARIANT_NAMES]
    if bad:
        raise UserError(f"unknown variant(s) {bad}; accepted: {', '.join(VARIANT_NAMES)}")
    return names


OFFLINE_LEARNERS = ("iql", "sac")  # kinds of tacex_dsrl.learner.LEARNERS


def _weights_name(text: str) -> str:
    try:  # "0,1.0,0" is "0,1,0"
        return str(parse_weights(text)) if text not in BASELINES else text
    except UserError:
        return text


def cpu_learner_config() -> LearnerConfig:
    """The learner the CPU experiment uses (``cpu`` preset), as measured in shared/EXPLORATION-NOTES.md.

    The authors' reward-free explorer: a frozen random encoder shared by the
    actor, the critic and the ensemble, and the z-scored information gain as
    the SAC reward. Deviations from the paper's table, all for CPU time:
    actor/critic MLPs (128, 128), dynamics members (128, 128), batch 128,
    UTD 1, warm-up 2000 steps (the authors': 10k), discount 0.99 per 50 ms
    step (the paper's 0.999 is per LIBERO env step of DSRL chunks). DrQ
    trains its own encoder of CNN channels (8, 8) and latents 32. The gain is
    the authors' log-ratio (the library default is the norm, by measurement
    on the short problem): this preset reproduces their explorer.
    """
    return LearnerConfig(
        encoder=EncoderConfig(
            cnn_channels=(8, 8), visual_latent_dim=32, tactile_hidden=(64,), tactile_latent_dim=32, frozen=True
        ),
        sac=SACConfig(hidden=(128, 128), actor_lr=3e-4),
        dynamics=DynamicsConfig(hidden=(128, 128), bonus="intrinsic", aggregation="log_ratio"),
        train=TrainConfig(batch_size=128, discount=0.99, utd=1, warmup_steps=2000, query_frequency=1),
    )


def paper_learner_config() -> LearnerConfig:
    """The paper's and authors' sizes (a GPU job): paper encoders and MLPs, batch 256, 10k warm-up, UTD 1."""
    return LearnerConfig(
        encoder=EncoderConfig(frozen=True),
        dynamics=DynamicsConfig(bonus="intrinsic", aggregation="log_ratio"),
        train=TrainConfig(batch_size=256, discount=0.99, utd=1, warmup_steps=10_000, query_frequency=1),
    )


@dataclass(frozen=True)
class ExperimentConfig:
    """Sizes of one experiment.

    Args:
        scenes: Scene names (``"single"``, ``"multi"``).
        variants: Variant names, a subset of `VARIANT_NAMES` (`explorers` gives the typed values).
        seeds: Seeds; each (scene, variant, seed) is one run.
        steps: Env steps of exploration (and of DrQ's online training).
        episode_steps: Episode length.
        offline_learner: The offline phase's learner: ``"iql"`` (the ``cpu``
            preset's, by measurement on the offline control) or ``"sac"`` (the
            paper's and the ``paper`` preset's).
        offline_updates: Offline gradient steps per run.
        eval_every: Offline updates between evaluations.
        eval_episodes: Episodes per evaluation.
        curve_window: Steps per point of the pad-contact curve.
        tail_fraction: Share of the run at its end over which the headline
            pad-contact frequency is measured (where the explorer has learned).
        checkpoint_every: Env steps between resumable checkpoints (0: none).
        start_xy_range: Episodes start with the hand within +-this (metres)
            of the table centre in x and y (0.12: anywhere over the table; 0:
            right above the single scene's cube, the short preset's cheap problem).
        keep_buffers: Keep each run's buffer.safetensors after its offline
            phase (about 1.5 GB per 60k tactile steps; ``tacex-dsrl offline``
            needs them).
        learner: Learner sizes (default `cpu_learner_config`).
        num_envs: Envs per run, each in its own worker process (``--num-envs``);
            1 is the single in-process env. N > 1 runs them in episode rounds
            (``tacex_dsrl.exploration``), env i seeded ``seed * 1000 + i``.
    """

    scenes: tuple[str, ...] = ("single", "multi")
    variants: tuple[str, ...] = VARIANT_NAMES
    seeds: tuple[int, ...] = (0, 1, 2)
    steps: int = 60_000
    episode_steps: int = 100
    offline_learner: str = "iql"
    # IQL on the offline control (50% noisy scripted lifts) first lifted at 8000 updates and lifted in 2 of 3
    # episodes from 10k on (experiments/results/README.md); SAC never did, at any budget up to 30k.
    offline_updates: int = 20_000
    eval_every: int = 1000
    eval_episodes: int = 2
    curve_window: int = 2000
    tail_fraction: float = 0.2
    checkpoint_every: int = 10_000
    start_xy_range: float = 0.12
    keep_buffers: bool = False
    learner: LearnerConfig = field(default_factory=cpu_learner_config)
    num_envs: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.num_envs, int) or not 1 <= self.num_envs <= MAX_ENVS:
            raise UserError(f"num_envs must be an integer from 1 to {MAX_ENVS}, got {self.num_envs!r}")
        bad = [v for v in self.variants if v not in VARIANT_NAMES]
        if bad:
            raise UserError(f"unknown variant(s) {bad}; accepted: {', '.join(VARIANT_NAMES)}")
        if not self.scenes or not all(isinstance(s, str) and s for s in self.scenes):
            raise UserError(f"scenes must be a non-empty tuple of scene names, got {self.scenes!r}")
        if not self.seeds or not all(isinstance(s, int) and s >= 0 for s in self.seeds):
            raise UserError(f"seeds must be a non-empty tuple of integers >= 0, got {self.seeds!r}")
        for name in ("steps", "episode_steps", "curve_window", "eval_every", "eval_episodes"):
            if getattr(self, name) <= 0:
                raise UserError(f"{name} must be positive, got {getattr(self, name)}")
        if self.offline_learner not in OFFLINE_LEARNERS:
            raise UserError(
                f"unknown offline learner {self.offline_learner!r}; accepted: {', '.join(OFFLINE_LEARNERS)}"
            )
        if self.offline_updates < 0 or self.checkpoint_every < 0:
            raise UserError("offline_updates and checkpoint_every must be non-negative")
        if not 0.0 < self.tail_fraction <= 1.0:
            raise UserError(f"tail_fraction must be in (0, 1], got {self.tail_fraction}")

    @property
    def explorers(self) -> tuple[ExploreVariant, ...]:
        """The variants as typed values, in the order of `variants`."""
        return tuple(as_variant(name) for name in self.variants)


def short_learner_config() -> LearnerConfig:
    """The main job's learner: `cpu_learner_config` made smaller and more myopic for 30-step episodes."""
    return LearnerConfig(
        encoder=EncoderConfig(frozen=True, frozen_dim=32),
        sac=SACConfig(hidden=(64, 64), actor_lr=3e-4),
        dynamics=DynamicsConfig(hidden=(64, 64), bonus="intrinsic"),
        train=TrainConfig(batch_size=64, discount=0.95, utd=1, warmup_steps=500, query_frequency=1),
    )


PRESETS: dict[str, ExperimentConfig] = {
    # A few minutes on 2 CPU cores: the README's main job. The hand starts right above the cube and
    # episodes last 30 steps, so that 4000 steps are enough to see tactile curiosity seek contact.
    # No offline phase: at 4000 steps neither variant lifts the cube often enough for a return to show.
    "short": ExperimentConfig(
        scenes=("single",),
        variants=("0,1,0", "random"),
        seeds=(0, 1),
        steps=4000,
        episode_steps=30,
        offline_updates=0,
        eval_every=100,
        eval_episodes=1,
        curve_window=400,
        checkpoint_every=0,
        start_xy_range=0.0,
        keep_buffers=True,
        learner=short_learner_config(),
    ),
    # The section 4.1 experiment at CPU scale (tens of minutes per run; resumable).
    "cpu": ExperimentConfig(),
    # The authors' sizes (a GPU job): 10k warm-up then 1.5M steps, 5 seeds, paper networks.
    "paper": ExperimentConfig(
        seeds=(0, 1, 2, 3, 4),
        steps=1_500_000,
        offline_learner="sac",
        offline_updates=100_000,
        eval_every=10_000,
        eval_episodes=10,
        curve_window=50_000,
        checkpoint_every=100_000,
        learner=paper_learner_config(),
    ),
}


def uses_images(variant: str | ExploreVariant) -> bool:
    """Whether a variant's learner reads the camera: a visual weight, or DrQ.

    The others read state and tactile only, so their env never renders (about
    2000 steps/s instead of about 180 here); the CPU budget rests on it.

    Args:
        variant: A variant or its name (``random``, ``drq``, weights ``"1,1,0"``).
    """
    return as_variant(variant).images


def build_learner(variant: str | ExploreVariant, spec, action_dim: int, cfg: LearnerConfig):
    """The learner of a variant: MaxInfoSAC with its weights, DrQ, or None for random.

    Args:
        variant: A variant or its name.
        spec: Observation spec of the env.
        action_dim: Action size.
        cfg: Learner configuration.
    """
    return as_variant(variant).make_learner(spec, action_dim, cfg)


def modalities(variant: ExploreVariant) -> tuple[str, ...]:
    """The observation keys a variant's learner (and buffer) read."""
    return ("image", "tactile", "state") if variant.images else ("tactile", "state")


def run_dir(root: Path, scene: str, variant: str | ExploreVariant, seed: int) -> Path:
    """Where one run's files live (``<root>/<scene>/010/seed0`` for weights 0,1,0).

    Args:
        root: The experiment root.
        scene: Scene name.
        variant: A variant or its name.
        seed: Run seed.
    """
    return Path(root) / scene / as_variant(variant).name.replace(",", "") / f"seed{seed}"


def explore_run(env, scene: str, variant: str | ExploreVariant, seed: int, cfg: ExperimentConfig, out: Path) -> dict:
    """One exploration (or DrQ) run on ``env``, resumed from ``out/checkpoint``; writes buffer and explore.json.

    Args:
        env: The scene's env, built for ``seed`` and rendering only if ``variant.images``
            (the caller closes it); or a ``tacex_dsrl.vector.EnvPool`` of ``cfg.num_envs`` such envs,
            env i built for ``tacex_dsrl.vector.worker_seed(seed, i)`` (DrQ's online evaluation runs on env 0).
        scene: Scene name (recorded).
        variant: A variant or its name.
        seed: Run seed (torch, actions, resets).
        cfg: Experiment sizes.
        out: The run directory.

    Returns:
        The metrics written to explore.json.
    """
    variant = as_variant(variant)
    torch.manual_seed(seed)
    spec = spec_of(env.observation_space, modalities(variant))
    adim = env.action_space.shape[0]
    learner = variant.make_learner(spec, adim, cfg.learner)
    objects = list(env.apply(_object_names, indices=[0])[0] if isinstance(env, EnvPool) else env.unwrapped.object_names)
    buffer = make_buffer(spec, adim, len(objects), cfg.steps, seed)
    out.mkdir(parents=True, exist_ok=True)
    log = run_exploration(
        env,
        learner,
        buffer,
        cfg.steps,
        cfg.learner.train,
        seed,
        reward=variant.reward,
        checkpoint_dir=out / "checkpoint",
        checkpoint_every=cfg.checkpoint_every,
        log_every=max(1, cfg.curve_window // 4),
    )
    result = {
        "scene": scene,
        "variant": variant.name,
        "seed": seed,
        "steps": cfg.steps,
        "grad_steps": log.grad_steps,
        "seconds": log.seconds,
        "num_envs": env.n if isinstance(env, EnvPool) else 1,
        "objects": objects,
        "images": variant.images,
        **exploration_metrics(log, cfg),
        "history": log.history,
        "diagnostics": contact_diagnostics(learner, buffer, seed=seed) if learner is not None else {},
    }
    if not variant.offline:
        if learner is None:
            raise ValueError(f"variant {variant.name} is evaluated online but builds no learner")
        eval_env = EnvView(env, 0) if isinstance(env, EnvPool) else env
        result["online_return"] = evaluate_policy(eval_env, learner, cfg.eval_episodes * 5, seed=10_000 + seed)
    buffer.save(out / "buffer.safetensors")
    (out / "explore.json").write_text(json.dumps(result, indent=1))
    shutil.rmtree(out / "checkpoint", ignore_errors=True)
    return result


def _object_names(env) -> tuple[str, ...]:
    return tuple(env.unwrapped.object_names)


def exploration_metrics(log, cfg: ExperimentConfig) -> dict:
    """The section 4.1 metrics of one run's log (pad contact first; hand contact and strict grasps beside it)."""
    pad_onsets = metrics.grasp_counts(log.pad_contact, log.episode_starts)
    grasps = metrics.grasp_counts(log.grasped, log.episode_starts)
    _, curve = metrics.interaction_curve(log.pad_contact, cfg.curve_window)
    return {
        "pad_contact_frequency": metrics.tail_frequency(log.pad_contact, cfg.tail_fraction),
        "pad_contact_frequency_all": metrics.interaction_frequency(log.pad_contact),
        "pad_contact_per_object": log.pad_contact.mean(axis=0).tolist(),
        "pad_contact_curve": curve.tolist(),
        "curve_window": cfg.curve_window,
        "hand_contact_frequency": metrics.tail_frequency(log.touched, cfg.tail_fraction),
        "grasp_frequency": metrics.tail_frequency(log.grasped, cfg.tail_fraction),
        "grasp_counts": grasps.tolist(),
        "effective_objects": metrics.effective_objects(grasps),
        "pad_contact_counts": pad_onsets.tolist(),
        "effective_objects_contact": metrics.effective_objects(pad_onsets),
        "task_return_per_episode": float(log.task_rewards.sum() / max(1, log.episode_starts.sum())),
    }


def offline_run(eval_env, reward_fn: Callable, scene: str, seed: int, cfg: ExperimentConfig, out: Path) -> dict:
    """Relabels a run's frozen buffer and trains ``cfg.offline_learner`` on state + tactile; writes offline.json.

    Every variant's offline learner reads the same modalities (state and
    tactile), so offline returns compare the data, not the inputs.

    Args:
        eval_env: The scene's env without images, used only for evaluation episodes (the caller closes it).
        reward_fn: Object positions (n, n_obj, 3) -> rewards (n,), the scene's downstream task.
        scene: Scene name (recorded).
        seed: Run seed.
        cfg: Experiment sizes.
        out: The run directory holding buffer.safetensors.

    Raises:
        FileNotFoundError: ``out`` holds no buffer.
    """
    path = Path(out) / "buffer.safetensors"
    if not path.exists():
        raise FileNotFoundError(f"no exploration buffer at {path}; run `tacex-dsrl explore` for it first")
    frozen = FrozenBuffer(relabel(ReplayBuffer.load(path), reward_fn))
    _, log = train_offline_policy(frozen, eval_env, seed, cfg)
    result = {
        "scene": scene,
        "seed": seed,
        "learner": cfg.offline_learner,
        "updates": cfg.offline_updates,
        "eval_updates": log.eval_updates,
        "eval_returns": log.eval_returns,
        "final_return": log.final_return,
        "offline_seconds": log.seconds,
        "relabelled_reward_sum": float(frozen._buffer.fields["rewards"][: len(frozen)].sum()),
    }
    (Path(out) / "offline.json").write_text(json.dumps(result, indent=1))
    return result


def train_offline_policy(
    frozen: FrozenBuffer, eval_env, seed: int, cfg: ExperimentConfig
) -> tuple[SACLearner, OfflineLog]:
    """The offline phase of `offline_run` on a relabelled, frozen buffer: ``cfg.offline_learner`` on state + tactile.

    The state is standardized by the buffer's own statistics (saved with the
    learner): raw, the pad position spans centimetres beside tactile features
    of order 1, and on the offline control neither learner reached the cube.

    Args:
        frozen: The relabelled buffer.
        eval_env: The scene's env without images, for the evaluation episodes only.
        seed: Torch seed; evaluation episodes reset with ``10_000 + seed`` onwards.
        cfg: Experiment sizes (``offline_learner``, ``offline_updates``, ``eval_every``,
            ``eval_episodes``, the learner).

    Returns:
        (the trained learner, its OfflineLog).
    """
    from tacex_dsrl.learner import LEARNERS

    torch.manual_seed(seed)
    spec = dataclasses.replace(frozen.spec, image_shape=None)
    lc = cfg.learner
    lc = dataclasses.replace(lc, encoder=dataclasses.replace(lc.encoder, normalize_state=True))
    learner = LEARNERS[cfg.offline_learner](spec, frozen.action_dim, lc)  # OFFLINE_LEARNERS are learner kinds
    if learner.encoder.normalize_state:  # False without a state
        mean, std = frozen.state_statistics()
        learner.encoder.set_state_statistics(torch.from_numpy(mean), torch.from_numpy(std))
    log = train_offline(
        learner,
        frozen,
        cfg.offline_updates,
        cfg.learner.train.batch_size,
        lambda lrn: evaluate_policy(eval_env, lrn, cfg.eval_episodes, seed=10_000 + seed),
        cfg.eval_every,
    )
    return learner, log


SUMMARY_KEYS = (
    "pad_contact_frequency",
    "pad_contact_frequency_all",
    "hand_contact_frequency",
    "grasp_frequency",
    "effective_objects",
    "effective_objects_contact",
    "final_return",
    "relabelled_reward_sum",
    "online_return",
)
SAFETY_KEYS = (  # per run in explore.json's ``safety`` (tasks.safety.ForceCap.stats); per row as mean ± s.e.
    "peak_force_mean",
    "peak_force_max",
    "violations",
    "interventions",
    "intervention_rate",
    "violation_rate",
)


def summarize(root: Path, cfg: ExperimentConfig) -> dict:
    """Mean and standard error over seeds of every metric, per scene and variant; writes summary.json, table.md.

    Also the paired per-seed differences of (0,1,0)'s pad-contact frequency
    against random and against each variant without tactile weight, per
    modality the mean ``sigma_contact`` / ``sigma_free`` of the learners, the
    paired per-seed differences of (1,1,0) minus (0,1,0) in 2^H (`DIVERSITY_KEYS`,
    the multi-scene goal: ``summary["scenes"][scene]["paired_diversity"]``), and,
    for runs whose explore.json has ``safety``, the force figures as the row's
    ``safety`` (`safety_row`: ``summary["scenes"][scene]["variants"][variant]["safety"]["peak_force_mean"]``).

    Args:
        root: The experiment root.
        cfg: The experiment (which scenes, variants, seeds to read).
    """
    summary: dict = {"config": to_dict(cfg), "scenes": {}}
    for scene in cfg.scenes:
        seed_runs: dict[str, dict[int, dict]] = {}  # variant -> seed -> the run's JSON
        for variant in cfg.variants:
            runs = {s: read_run(run_dir(root, scene, variant, s)) for s in cfg.seeds}
            runs = {s: r for s, r in runs.items() if r}
            if runs:
                seed_runs[variant] = runs
        summary["scenes"][scene] = scene_block(seed_runs)
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    (root / "summary.json").write_text(json.dumps(summary, indent=1))
    (root / "table.md").write_text(format_table(summary))
    for scene, block in summary["scenes"].items():  # per scene too, so runs of one scene do not hide the other's
        one = {"config": summary["config"], "scenes": {scene: block}}
        (root / f"{scene}_summary.json").write_text(json.dumps(one, indent=1))
        (root / f"{scene}_table.md").write_text(format_table(one))
    return summary


def scene_block(seed_runs: dict[str, dict[int, dict]]) -> dict:
    """One scene's part of the summary: a row per variant and the paired per-seed differences.

    Args:
        seed_runs: Variant -> seed -> that run's metrics (explore.json and offline.json merged).

    Returns:
        ``{"variants": {variant: summary_row}, "paired": ..., "paired_diversity": ...}``.
    """
    pad: dict[str, dict[int, Any]] = {  # variant -> seed -> pad-contact frequency
        v: {s: r.get("pad_contact_frequency") for s, r in runs.items()} for v, runs in seed_runs.items()
    }
    return {
        "variants": {v: summary_row(runs) for v, runs in seed_runs.items()},
        "paired": paired(pad),
        "paired_diversity": paired_diversity(seed_runs),
    }


def summary_row(runs: dict[int, dict]) -> dict:
    """Mean ± s.e. over seeds of `SUMMARY_KEYS`, summed counts, the curves in seed order, modality means.

    Args:
        runs: Seed -> that run's metrics (explore.json and offline.json merged), at least one.
    """
    vals = [runs[s] for s in sorted(runs)]
    row: dict[str, Any] = {
        key: metrics.mean_stderr([r[key] for r in vals if key in r])
        for key in SUMMARY_KEYS
        if any(key in r for r in vals)
    }
    row["grasp_counts"] = np.sum([r["grasp_counts"] for r in vals], axis=0).tolist()
    row["pad_contact_counts"] = np.sum([r["pad_contact_counts"] for r in vals], axis=0).tolist()
    row["curves"] = [r["pad_contact_curve"] for r in vals]
    row["seeds"] = sorted(runs)
    row["n_seeds"] = len(runs)
    row["modalities"] = _modality_means([r.get("diagnostics", {}) for r in vals])
    safety = safety_row([r["safety"] for r in vals if isinstance(r.get("safety"), dict)])
    if safety:
        row["safety"] = safety
    return row


def safety_row(runs: list[dict]) -> dict:
    """Mean ± s.e. over seeds of each run's force figures (``tasks.safety.ForceCap.stats``); {} for no runs.

    Args:
        runs: One ``safety`` dict per seed (from explore.json).

    Returns:
        ``{key: (mean, s.e.) for key in SAFETY_KEYS}`` (``violation_rate``: violations per step
        of each run), with ``peak_force_largest`` (the largest episode peak of all seeds),
        ``n_seeds``, ``max_force`` (the level violations count at) and ``enforced`` (a cap, or a
        measure-only run); the last two are lists when the seeds differ.
    """
    if not runs:
        return {}
    per_run = [{**r, "violation_rate": r["violations"] / r["steps"] if r.get("steps") else 0.0} for r in runs]
    row: dict[str, Any] = {
        key: metrics.mean_stderr([r[key] for r in per_run]) for key in SAFETY_KEYS if all(key in r for r in per_run)
    }
    if all("peak_force_max" in r for r in runs):
        row["peak_force_largest"] = max(float(r["peak_force_max"]) for r in runs)
    for key in ("max_force", "enforced"):
        values = sorted({r.get(key) for r in runs}, key=str)
        row[key] = values[0] if len(values) == 1 else values
    row["n_seeds"] = len(runs)
    return row


def _modality_means(diagnostics: list[dict]) -> dict:
    out: dict = {}
    for d in diagnostics:
        for mod, vals in d.get("modalities", {}).items():
            for key, v in vals.items():
                out.setdefault(mod, {}).setdefault(key, []).append(v)
    return {mod: {k: metrics.mean_stderr(v) for k, v in vals.items()} for mod, vals in out.items()}


def paired(per_seed: dict[str, dict[int, float]]) -> dict:
    """(0,1,0) minus each other variant, and their ratio, over the seeds both ran."""
    ref = per_seed.get("0,1,0")
    if not ref:
        return {}
    out = {}
    for variant, vals in per_seed.items():
        seeds = sorted(set(ref) & set(vals))
        if variant == "0,1,0" or not seeds:
            continue
        diffs = [ref[s] - vals[s] for s in seeds]
        mean_other = float(np.mean([vals[s] for s in seeds]))
        out[variant] = {
            "seeds": seeds,
            "difference": metrics.mean_stderr(diffs),
            "ratio_of_means": float(np.mean([ref[s] for s in seeds]) / mean_other) if mean_other else None,
        }
    return out


DIVERSITY_KEYS = {"effective_objects_contact": "2^H pad contacts", "effective_objects": "2^H grasps"}


def paired_diversity(seed_runs: dict[str, dict[int, dict]], a: str = "1,1,0", b: str = "0,1,0") -> dict:
    """``a`` minus ``b`` in each of `DIVERSITY_KEYS`, per seed both ran: per-seed values and mean ± s.e.

    Empty in a one-object scene (every run's ``objects`` lists one), where 2^H is 1 by definition.
    """
    out: dict = {}
    runs_a, runs_b = seed_runs.get(a, {}), seed_runs.get(b, {})
    if all(len(r.get("objects", ())) == 1 for r in (*runs_a.values(), *runs_b.values())):
        return out
    for key in DIVERSITY_KEYS:
        seeds = sorted(s for s in set(runs_a) & set(runs_b) if key in runs_a[s] and key in runs_b[s])
        if seeds:
            diffs = [runs_a[s][key] - runs_b[s][key] for s in seeds]
            out[key] = {
                "minuend": a,
                "subtrahend": b,
                "seeds": seeds,
                "per_seed": [[runs_a[s][key], runs_b[s][key]] for s in seeds],
                "difference": metrics.mean_stderr(diffs),
            }
    return out


def read_run(path: Path) -> dict:
    """A run directory's explore.json and offline.json merged, less their wall-clock ``seconds``; {} if neither."""
    result = {}
    for name in ("explore.json", "offline.json"):
        if (path / name).exists():
            data = json.loads((path / name).read_text())
            result.update({k: v for k, v in data.items() if k not in ("seconds",)})
    return result


def format_table(summary: dict) -> str:
    """The summary as Markdown: per scene a table (mean ± s.e. over seeds) and the paired differences."""
    lines = []
    for scene, block in summary["scenes"].items():
        rows = block["variants"]
        lines += [
            f"### {scene}",
            "",
            "| variant (w_v,w_i,w_z) | seeds | pad contact (last 20%) | pad contact (all) "
            "| hand contact (last 20%) | strict grasp (last 20%) | 2^H grasps | 2^H pad contacts "
            "| offline return | relabelled reward sum | DrQ online return | tactile gain contact / free "
            "| episode peak force (N) | violations / interventions per 1k steps |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for variant, row in rows.items():
            cell = lambda k, row=row: "–" if k not in row else f"{row[k][0]:.3f} ± {row[k][1]:.3f}"
            tac = row["modalities"].get("tactile", {})
            gains = (
                f"{tac['gain_contact'][0]:.2f} / {tac['gain_free'][0]:.2f}"
                if "gain_contact" in tac and "gain_free" in tac
                else "–"
            )
            force, rates = _safety_cells(row.get("safety"))
            lines.append(
                f"| {variant} | {row['n_seeds']} | {cell('pad_contact_frequency')} "
                f"| {cell('pad_contact_frequency_all')} | {cell('hand_contact_frequency')} "
                f"| {cell('grasp_frequency')} | {cell('effective_objects')} | {cell('effective_objects_contact')} "
                f"| {cell('final_return')} | {cell('relabelled_reward_sum')} | {cell('online_return')} | {gains} "
                f"| {force} | {rates} |"
            )
        if block["paired"]:
            lines += [
                "",
                "Paired per-seed difference of (0,1,0)'s pad contact (last 20%) minus each variant's:",
                "",
                "| against | seeds | difference (mean ± s.e.) | ratio of means |",
                "|---|---|---|---|",
            ]
            for variant, p in block["paired"].items():
                ratio = "–" if p["ratio_of_means"] is None else f"{p['ratio_of_means']:.1f}x"
                lines.append(
                    f"| {variant} | {p['seeds']} | {p['difference'][0]:+.3f} ± {p['difference'][1]:.3f} | {ratio} |"
                )
        diversity = block.get("paired_diversity") or {}
        if diversity:
            first = next(iter(diversity.values()))
            a, b = first["minuend"], first["subtrahend"]
            lines += [
                "",
                f"Paired per-seed difference of ({a}) minus ({b}) in 2^H:",
                "",
                f"| metric | seeds | per seed ({a} / {b}) | difference (mean ± s.e.) |",
                "|---|---|---|---|",
            ]
            for key, d in diversity.items():
                pairs = ", ".join(f"{x:.2f} / {y:.2f}" for x, y in d["per_seed"])
                diff = f"{d['difference'][0]:+.3f} ± {d['difference'][1]:.3f}"
                lines.append(f"| {DIVERSITY_KEYS[key]} | {d['seeds']} | {pairs} | {diff} |")
        lines.append("")
    return "\n".join(lines)


def _safety_cells(safety: dict | None) -> tuple[str, str]:
    """The table's two force cells of a row's ``safety`` (`safety_row`): the mean episode peak (N, ± s.e.; the
    largest peak of all seeds), and violations / interventions per 1000 steps at the level they count at."""
    if not safety or "peak_force_mean" not in safety:
        return "–", "–"
    mean, se = safety["peak_force_mean"]
    largest = safety.get("peak_force_largest")
    peak = f"{mean:.2f} ± {se:.2f}" + (f" (max {largest:.1f})" if largest is not None else "")
    if "violation_rate" not in safety or "intervention_rate" not in safety:
        return peak, "–"
    level = safety.get("max_force")
    at = f" at {level:g} N" if isinstance(level, (int, float)) else ""
    v, i = safety["violation_rate"], safety["intervention_rate"]
    return peak, f"{1000 * v[0]:.1f} ± {1000 * v[1]:.1f} / {1000 * i[0]:.1f} ± {1000 * i[1]:.1f}{at}"
