"""``tacex-dsrl explore``: reward-free TacEx exploration runs (and the random / DrQ baselines).

Runs every (scene, variant, seed) of a preset, or of the ones given: the
reward-free exploration (resuming from the run's checkpoint if it was
stopped), then offline SAC on the relabelled buffer; then the summary table
and the plots. ``tacex-dsrl offline`` re-runs the offline phase on kept buffers.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from cli.experiment_args import add_selection_arguments, env_fn, experiment_config
from tacex_dsrl.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the explore options.

    Args:
        parser: The subcommand's parser.
    """
    add_selection_arguments(parser)
    parser.add_argument("--resume", action="store_true",
                        help="continue: skip finished runs, resume stopped ones from their checkpoint")
    parser.add_argument("--overwrite", action="store_true", help="replace runs that already exist")
    parser.add_argument("--summary-only", action="store_true",
                        help="run nothing: write the table, summary and plots of the finished runs under --out")


def run(args: argparse.Namespace) -> int:
    """Runs the exploration runs; returns the exit status.

    Args:
        args: Parsed options.
    """
    import shutil

    from tacex_dsrl import explore_experiment as ex
    from tacex_dsrl.plots import plot_all
    from tasks.explore.env import pick_place_reward

    cfg, root = experiment_config(args)
    todo = [] if args.summary_only else [(sc, v, s) for sc in cfg.scenes for v in cfg.variants for s in cfg.seeds]
    for scene, variant, seed in todo:
        out = ex.run_dir(root, scene, variant, seed)
        if out.exists() and any(out.iterdir()) and not args.resume:
            if not args.overwrite:
                raise UserError(f"{str(out)!r} already holds a run; pass --resume to continue it or --overwrite to replace it")
            shutil.rmtree(out)
        r = ex.run_one(env_fn(cfg), pick_place_reward, scene, variant, seed, cfg, out)
        offline = f", offline return {r['final_return']:.3f}" if "final_return" in r else ""
        print(f"{scene} {variant} seed {seed}: pad contact {r['pad_contact_frequency']:.3f} (last "
              f"{cfg.tail_fraction:.0%}), hand contact {r['hand_contact_frequency']:.3f}, grasps {r['grasp_counts']}"
              f"{offline}, {r['seconds']:.0f} s", flush=True)
    summary = ex.summarize(root, cfg)
    print((Path(root) / "table.md").read_text())
    for path in plot_all(summary, root, cfg.curve_window):
        print(f"plot: {path}")
    print(f"runs: {root}")
    return 0
