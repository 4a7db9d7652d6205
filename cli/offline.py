"""``tacex-dsrl offline``: relabel frozen exploration buffers with the pick-and-place reward, train SAC offline.

Reads the runs ``tacex-dsrl explore`` wrote under ``--out`` (same preset and
selection), trains and evaluates one offline SAC per run without stepping
the exploration env, then writes summary.json, table.md and the PNG figures.
"""

from __future__ import annotations

import argparse

from cli.experiment_args import add_selection_arguments, env_fn, experiment_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the offline options.

    Args:
        parser: The subcommand's parser.
    """
    add_selection_arguments(parser)
    parser.add_argument("--resume", action="store_true", help="skip runs whose offline.json already exists")


def run(args: argparse.Namespace) -> int:
    """Trains the offline learners and writes the summary; returns the exit status.

    Args:
        args: Parsed options.
    """
    from tacex_dsrl import explore_experiment as ex
    from tacex_dsrl.plots import plot_all
    from tasks.explore.env import pick_place_reward

    cfg, root = experiment_config(args)
    cfg = ex.dataclasses.replace(cfg, keep_buffers=True)
    for scene in cfg.scenes:
        for variant in (v for v in cfg.variants if v != "drq"):
            for seed in cfg.seeds:
                out = ex.run_dir(root, scene, variant, seed)
                if args.resume and (out / "offline.json").exists():
                    continue
                r = ex.offline_one(env_fn(cfg), pick_place_reward, scene, seed, cfg, out)
                print(f"{scene} {variant} seed {seed}: offline return {r['final_return']:.3f} "
                      f"(relabelled reward sum {r['relabelled_reward_sum']:.1f}), {r['seconds']:.0f} s", flush=True)
    summary = ex.summarize(root, cfg)
    print((root / "table.md").read_text())
    for path in plot_all(summary, root, cfg.curve_window):
        print(f"plot: {path}")
    return 0
