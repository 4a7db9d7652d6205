"""Options shared by ``tacex-dsrl explore`` and ``tacex-dsrl offline``."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from tacex_dsrl.errors import UserError, user_input


def add_selection_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds --preset, --out and the scene / variant / seed / size overrides.

    Args:
        parser: The subcommand's parser.
    """
    parser.add_argument("--preset", default="short",
                        help="experiment sizes: short (the main job, minutes), cpu (the CPU-scale result, tens of "
                             "minutes per run, resumable) or paper (the authors' sizes, a GPU job) (default: short)")
    parser.add_argument("--out", type=Path, default=None, help="output root (default: runs/explore-<preset>)")
    parser.add_argument("--scenes", default=None, help="comma list of scenes: single, multi (default: the preset's)")
    parser.add_argument("--variants", default=None,
                        help="semicolon list of variants: weights like 0,1,0, random, drq (default: the preset's)")
    parser.add_argument("--seeds", default=None, help="comma list of seeds (default: the preset's)")
    parser.add_argument("--steps", type=int, default=None, help="exploration env steps per run (default: the preset's)")
    parser.add_argument("--offline-updates", type=int, default=None, help="offline SAC updates (default: the preset's)")
    parser.add_argument("--keep-buffers", action="store_true",
                        help="keep each run's buffer.safetensors after its offline phase (default: the preset's)")
    parser.add_argument("--bonus", choices=("intrinsic", "maxinfo"), default=None,
                        help="intrinsic: the z-scored information gain is the SAC reward (the authors' explorer); "
                             "maxinfo: eq. (4), lambda times it in the critic target and actor (default: the preset's)")
    parser.add_argument("--aggregation", choices=("norm", "log_ratio"), default=None,
                        help="how sigma is aggregated per modality: norm (eq. 4) or log_ratio (the authors') "
                             "(default: the preset's)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (default: 1)")


def experiment_config(args: argparse.Namespace):
    """The ExperimentConfig and output root the options ask for.

    Raises:
        UserError: On an unknown preset, scene, variant or a malformed seed list.
    """
    import torch

    from tacex_dsrl import explore_experiment as ex

    torch.set_num_threads(args.threads)
    if args.preset not in ex.PRESETS:
        raise UserError(f"unknown preset {args.preset!r}; accepted: {', '.join(ex.PRESETS)}")
    cfg = ex.PRESETS[args.preset]
    changes = {}
    if args.scenes:
        changes["scenes"] = tuple(s.strip() for s in args.scenes.split(","))
        bad = [s for s in changes["scenes"] if s not in ("single", "multi")]
        if bad:
            raise UserError(f"unknown scene(s) {bad}; accepted: single, multi")
    if args.variants:
        with user_input():
            changes["variants"] = ex.check_variants([v.strip() for v in args.variants.split(";")])
    if args.seeds:
        try:
            changes["seeds"] = tuple(int(s) for s in args.seeds.split(","))
        except ValueError:
            raise UserError(f"--seeds {args.seeds!r} is not a comma list of integers, e.g. 0,1,2") from None
    if getattr(args, "keep_buffers", False):
        changes["keep_buffers"] = True
    for name in ("steps", "offline_updates"):
        value = getattr(args, name)
        if value is not None:
            if value <= 0:
                raise UserError(f"--{name.replace('_', '-')} must be positive, got {value}")
            changes[name] = value
    with user_input():  # the config's own range checks
        dyn = {k: getattr(args, k) for k in ("bonus", "aggregation") if getattr(args, k, None)}
        if dyn:
            learner = cfg.learner
            changes["learner"] = dataclasses.replace(learner, dynamics=dataclasses.replace(learner.dynamics, **dyn))
        cfg = dataclasses.replace(cfg, **changes)
    return cfg, args.out or Path("runs") / f"explore-{args.preset}"


def env_fn(cfg):
    """(scene, seed, images) -> the exploration env, with the experiment's episode length."""
    import tasks

    return lambda scene, seed, images: tasks.make_env(f"explore/{scene}", images=images, seed=seed,
                                                      max_episode_steps=cfg.episode_steps,
                                                      start_xy_range=cfg.start_xy_range)
