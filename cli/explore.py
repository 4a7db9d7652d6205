"""``tacex-dsrl explore``: reward-free TacEx exploration runs (and the random / DrQ baselines).

Runs every (scene, variant, seed) of a preset, or of the ones given: the
reward-free exploration (resuming from the run's checkpoint if it was
stopped), then an offline learner (IQL; SAC with the paper preset) on the
relabelled buffer; then the summary table and the plots. ``tacex-dsrl
offline`` re-runs the offline phase on kept buffers. The work is
``app.explore.explore``.
"""

from __future__ import annotations

import argparse

from cli.experiment_args import add_selection_arguments, print_summary, selection


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the explore options.

    Args:
        parser: The subcommand's parser.
    """
    from tacex_dsrl.explore_experiment import ExperimentConfig

    add_selection_arguments(parser)
    parser.add_argument(
        "--num-envs",
        type=int,
        default=None,
        metavar="N",
        help="envs per run, each in its own worker process, stepped in lockstep episode rounds while the "
        "learner updates (utd updates per env step); env i of seed s is seeded s*1000+i; a stopped run "
        f"resumes with the same N (default: {ExperimentConfig.num_envs}, the single in-process env)",
    )
    parser.add_argument(
        "--resume", action="store_true", help="continue: skip finished runs, resume stopped ones from their checkpoint"
    )
    parser.add_argument("--overwrite", action="store_true", help="replace runs that already exist")
    parser.add_argument(
        "--summary-only",
        action="store_true",
        help="run nothing: write the table, summary and plots of the finished runs under --out",
    )


def run(args: argparse.Namespace) -> int:
    """Runs the exploration runs; returns the exit status.

    Args:
        args: Parsed options.
    """
    from app.explore import explore

    chosen = selection(args)
    _, plots = explore(
        chosen,
        resume=args.resume,
        overwrite=args.overwrite,
        summary_only=args.summary_only,
        report=lambda line: print(line, flush=True),
    )
    print_summary(chosen.root, plots)
    print(f"runs: {chosen.root}")
    return 0
