"""The section 4.1 experiment: exploration variants x seeds, offline SAC, DrQ, summary.

Layout under an output root::

    <root>/<scene>/<variant>/seed<k>/buffer.safetensors   frozen exploration data
                                     explore.json          metrics of the run
                                     offline.json          offline SAC evaluations
    <root>/summary.json, <root>/table.md, <root>/*.png

Variants are the weight strings of eq. (4) ("0,1,0", ...), ``random`` (uniform
random actions) and ``drq`` (DrQ online on the task reward, the online
baseline: it is evaluated, not trained offline). Envs come from the caller's
``env_fn(scene, seed)``, rewards from ``reward_fn(scene)``; nothing here
imports ``tasks``.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from tacex_dsrl import metrics
from tacex_dsrl.config import DynamicsConfig, EncoderConfig, LearnerConfig, SACConfig, TrainConfig, to_dict
from tacex_dsrl.exploration import evaluate_policy, make_buffer, run_exploration, spec_of
from tacex_dsrl.offline import FrozenBuffer, relabel, train_offline
from tacex_dsrl.replay import ReplayBuffer

WEIGHT_VARIANTS = ("0,1,0", "1,1,0", "1,0,0", "0,0,1", "0,1,1", "1,1,1")  # paper's (w_v, w_iota, w_z)
BASELINES = ("random", "drq")
VARIANTS = WEIGHT_VARIANTS + BASELINES


def cpu_learner_config() -> LearnerConfig:
    """The reduced learner the CPU experiment uses (paper sizes cost ~0.4-1 s per update here).

    Deviations from the paper's table, all for CPU time: CNN channels (8, 8)
    instead of (32, 32, 32, 32), visual/tactile latents 32, tactile MLP (64,),
    actor/critic MLPs (64, 64), dynamics members (64, 64), batch 32, UTD 1,
    warm-up 100 steps, discount 0.99 (per 50 ms step, episodes of 50 steps;
    the paper's 0.999 is for LIBERO chunks).
    """
    return LearnerConfig(
        encoder=EncoderConfig(cnn_channels=(8, 8), visual_latent_dim=32, tactile_hidden=(64,), tactile_latent_dim=32),
        sac=SACConfig(hidden=(64, 64)),
        dynamics=DynamicsConfig(hidden=(64, 64)),
        train=TrainConfig(batch_size=32, discount=0.99, utd=1, warmup_steps=100, query_frequency=1),
    )


@dataclass(frozen=True)
class ExperimentConfig:
    """Sizes of one experiment.

    Args:
        scenes: Scene names (``"single"``, ``"multi"``).
        variants: Subset of `VARIANTS`.
        seeds: Seeds; each (scene, variant, seed) is one run.
        steps: Env steps of exploration (and of DrQ's online training).
        episode_steps: Episode length.
        offline_updates: Offline SAC gradient steps per run.
        eval_every: Offline updates between evaluations.
        eval_episodes: Episodes per evaluation.
        curve_window: Steps per point of the interaction-frequency curve.
        learner: Learner sizes (default `cpu_learner_config`).
    """

    scenes: tuple[str, ...] = ("single", "multi")
    variants: tuple[str, ...] = VARIANTS
    seeds: tuple[int, ...] = (0, 1)
    steps: int = 1000
    episode_steps: int = 50
    offline_updates: int = 300
    eval_every: int = 30
    eval_episodes: int = 1
    curve_window: int = 100
    learner: LearnerConfig = field(default_factory=cpu_learner_config)


PRESETS: dict[str, ExperimentConfig] = {
    # A few minutes on 2 CPU cores: the README's main-job demonstration.
    "short": ExperimentConfig(scenes=("single",), variants=("0,1,0", "1,0,0", "random"), seeds=(0,), steps=200,
                              offline_updates=40, eval_every=4, curve_window=50,
                              learner=dataclasses.replace(cpu_learner_config(), train=dataclasses.replace(
                                  cpu_learner_config().train, warmup_steps=50))),
    "cpu": ExperimentConfig(),
}


def check_variants(variants) -> tuple[str, ...]:
    """Validates variant names; returns them as a tuple.

    Raises:
        ValueError: On a name outside `VARIANTS`.
    """
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        raise ValueError(f"unknown variant(s) {bad}; accepted: {', '.join(VARIANTS)}")
    return tuple(variants)


def build_learner(variant: str, spec, action_dim: int, cfg: LearnerConfig):
    """The learner of a variant: MaxInfoSAC with its weights, DrQ, or None for random."""
    from tacex_dsrl.drq import DrQLearner
    from tacex_dsrl.learner import MaxInfoSACLearner
    from tacex_dsrl.weights import parse_weights

    if variant == "random":
        return None
    if variant == "drq":
        return DrQLearner(spec, action_dim, cfg)
    return MaxInfoSACLearner(spec, action_dim, parse_weights(variant), cfg)


def run_dir(root: Path, scene: str, variant: str, seed: int) -> Path:
    """Where one run's files live."""
    return Path(root) / scene / variant.replace(",", "") / f"seed{seed}"


def explore_one(env_fn: Callable, scene: str, variant: str, seed: int, cfg: ExperimentConfig, out: Path) -> dict:
    """One exploration (or DrQ) run; writes buffer.safetensors and explore.json to ``out``.

    Args:
        env_fn: (scene, seed) -> env.
        scene: Scene name.
        variant: One of `VARIANTS`.
        seed: Run seed (torch, actions, resets).
        cfg: Experiment sizes.
        out: The run directory.

    Returns:
        The metrics written to explore.json.
    """
    torch.manual_seed(seed)
    env = env_fn(scene, seed)
    spec = spec_of(env.observation_space)
    adim = env.action_space.shape[0]
    learner = build_learner(variant, spec, adim, cfg.learner)
    buffer = make_buffer(spec, adim, len(env.object_names), cfg.steps, seed)
    log = run_exploration(env, learner, buffer, cfg.steps, cfg.learner.train, seed,
                          reward="task" if variant == "drq" else "none")
    counts = metrics.grasp_counts(log.grasped, log.episode_starts)
    _, curve = metrics.interaction_curve(log.touched, cfg.curve_window)
    result = {"scene": scene, "variant": variant, "seed": seed, "steps": cfg.steps, "grad_steps": log.grad_steps,
              "seconds": log.seconds, "objects": list(env.object_names),
              "interaction_frequency": metrics.interaction_frequency(log.touched),
              "interaction_curve": curve.tolist(), "curve_window": cfg.curve_window,
              "grasp_counts": counts.tolist(), "effective_objects": metrics.effective_objects(counts),
              "grasp_steps_fraction": float(log.grasped.any(axis=1).mean()),
              "task_return_per_episode": float(log.task_rewards.sum() / max(1, log.episode_starts.sum()))}
    if variant == "drq":
        result["online_return"] = evaluate_policy(env, learner, cfg.eval_episodes * 10, seed=10_000 + seed)
    out.mkdir(parents=True, exist_ok=True)
    buffer.save(out / "buffer.safetensors")
    (out / "explore.json").write_text(json.dumps(result, indent=1))
    env.close()
    return result


def offline_one(env_fn: Callable, reward_fn: Callable, scene: str, seed: int, cfg: ExperimentConfig, out: Path) -> dict:
    """Relabels a run's frozen buffer and trains SAC offline; writes offline.json.

    Args:
        env_fn: (scene, seed) -> env, used only for evaluation episodes.
        reward_fn: scene -> object positions (n, n_obj, 3) -> rewards (n,).
        scene: Scene name.
        seed: Run seed.
        cfg: Experiment sizes.
        out: The run directory holding buffer.safetensors.
    """
    from tacex_dsrl.learner import SACLearner

    path = Path(out) / "buffer.safetensors"
    if not path.exists():
        raise FileNotFoundError(f"no exploration buffer at {path}; run `tacex-dsrl explore` for it first")
    torch.manual_seed(seed)
    frozen = FrozenBuffer(relabel(ReplayBuffer.load(path), reward_fn(scene)))
    learner = SACLearner(frozen.spec, frozen.action_dim, cfg.learner)
    eval_env = env_fn(scene, 10_000 + seed)
    log = train_offline(learner, frozen, cfg.offline_updates, cfg.learner.train.batch_size,
                        lambda lrn: evaluate_policy(eval_env, lrn, cfg.eval_episodes, seed=10_000 + seed), cfg.eval_every)
    eval_env.close()
    result = {"scene": scene, "seed": seed, "updates": cfg.offline_updates, "eval_updates": log.eval_updates,
              "eval_returns": log.eval_returns, "final_return": log.final_return, "seconds": log.seconds,
              "relabelled_reward_sum": float(frozen._buffer.fields["rewards"][: len(frozen)].sum())}
    (Path(out) / "offline.json").write_text(json.dumps(result, indent=1))
    return result


def summarize(root: Path, cfg: ExperimentConfig) -> dict:
    """Mean and standard error over seeds of every metric, per scene and variant; writes summary.json, table.md.

    Args:
        root: The experiment root.
        cfg: The experiment (which scenes, variants, seeds to read).
    """
    summary: dict = {"config": to_dict(cfg), "scenes": {}}
    for scene in cfg.scenes:
        rows = {}
        for variant in cfg.variants:
            runs = [_read_run(run_dir(root, scene, variant, s)) for s in cfg.seeds]
            runs = [r for r in runs if r]
            if not runs:
                continue
            row = {key: metrics.mean_stderr([r[key] for r in runs if key in r])
                   for key in ("interaction_frequency", "effective_objects", "grasp_steps_fraction", "final_return",
                               "online_return") if any(key in r for r in runs)}
            row["grasp_counts"] = np.sum([r["grasp_counts"] for r in runs], axis=0).tolist()
            row["curves"] = [r["interaction_curve"] for r in runs]
            row["n_seeds"] = len(runs)
            rows[variant] = row
        summary["scenes"][scene] = rows
    root = Path(root)
    (root / "summary.json").write_text(json.dumps(summary, indent=1))
    (root / "table.md").write_text(format_table(summary))
    return summary


def _read_run(path: Path) -> dict:
    result = {}
    for name in ("explore.json", "offline.json"):
        if (path / name).exists():
            data = json.loads((path / name).read_text())
            result.update({k: v for k, v in data.items() if k not in ("seconds",)})
    return result


def format_table(summary: dict) -> str:
    """The summary as a Markdown table per scene (mean ± standard error over seeds)."""
    lines = []
    for scene, rows in summary["scenes"].items():
        lines += [f"### {scene}", "", "| variant (w_v,w_i,w_z) | seeds | interaction freq. | effective objects 2^H "
                  "| grasps per object (sum over seeds) | offline return (final 10 evals) | DrQ online return |",
                  "|---|---|---|---|---|---|---|"]
        for variant, row in rows.items():
            cell = lambda k: "–" if k not in row else f"{row[k][0]:.3f} ± {row[k][1]:.3f}"  # noqa: E731
            lines.append(f"| {variant} | {row['n_seeds']} | {cell('interaction_frequency')} | {cell('effective_objects')} "
                         f"| {row['grasp_counts']} | {cell('final_return')} | {cell('online_return')} |")
        lines.append("")
    return "\n".join(lines)
