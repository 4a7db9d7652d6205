"""``tacex-dsrl offline``: relabel frozen exploration buffers with the pick-and-place reward, train offline.

Reads the runs ``tacex-dsrl explore`` wrote under ``--out`` (same preset and
selection), trains and evaluates one offline learner (IQL or SAC,
``--offline-learner``) per run without stepping the exploration env, then
writes summary.json, table.md and the PNG figures. The work is
``app.explore.offline``.
"""

from __future__ import annotations

import argparse

from cli.experiment_args import add_selection_arguments, print_summary, selection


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
    from app.explore import offline

    chosen = selection(args)
    _, plots = offline(chosen, resume=args.resume, report=lambda line: print(line, flush=True))
    print_summary(chosen.root, plots)
    return 0
