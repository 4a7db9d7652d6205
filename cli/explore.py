"""``tacex-dsrl explore``: reward-free TacEx exploration runs (and the random / DrQ baselines).

Runs every (scene, variant, seed) of a preset, or of the ones given, writing
each run's frozen buffer and metrics, then the interaction-frequency plot.
``tacex-dsrl offline`` continues from the same output root.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cli.experiment_args import add_selection_arguments, env_fn, experiment_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the explore options.

    Args:
        parser: The subcommand's parser.
    """
    add_selection_arguments(parser)
    parser.add_argument("--resume", action="store_true", help="skip runs whose explore.json already exists")
    parser.add_argument("--overwrite", action="store_true", help="replace runs that already exist")


def run(args: argparse.Namespace) -> int:
    """Runs the exploration runs; returns the exit status.

    Args:
        args: Parsed options.
    """
    from tacex_dsrl import explore_experiment as ex
    from tacex_dsrl.plots import plot_interaction

    cfg, root = experiment_config(args)
    todo = [(sc, v, s) for sc in cfg.scenes for v in cfg.variants for s in cfg.seeds]
    for scene, variant, seed in todo:
        out = ex.run_dir(root, scene, variant, seed)
        if (out / "explore.json").exists():
            if args.resume:
                continue
            if not args.overwrite:
                raise ValueError(f"{str(out)!r} already holds a run; pass --resume to skip it or --overwrite to replace it")
        r = ex.explore_one(env_fn(cfg), scene, variant, seed, cfg, out)
        print(f"{scene} {variant} seed {seed}: interaction {r['interaction_frequency']:.3f}, grasps {r['grasp_counts']}, "
              f"2^H {r['effective_objects']:.2f}, {r['seconds']:.0f} s", flush=True)
    summary = ex.summarize(root, cfg)
    for scene in cfg.scenes:
        print(f"plot: {plot_interaction(summary, scene, Path(root) / f'{scene}_interaction.png', cfg.curve_window)}")
    print(f"runs: {root}")
    return 0
