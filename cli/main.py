"""Entry point of the ``tacex-dsrl`` command.

Each subcommand lives in its own module ``cli/<name>.py`` exposing
``add_arguments(parser)`` and ``run(args) -> int``; modules are imported only
when their subcommand runs, so ``tacex-dsrl --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from tacex_dsrl.errors import UserError

# name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "train": ("cli.train", "train a steering head on a tactile LIBERO task (DSRL, TacEx bonus, baselines)"),
    "eval": (
        "cli.eval",
        "success rate of any LeRobot policy on a tactile LIBERO task (or all eight), Gaussian or steered noise",
    ),
    "explore": (
        "cli.explore",
        "reward-free TacEx exploration runs (and random / DrQ baselines) in the exploration scenes",
    ),
    "offline": (
        "cli.offline",
        "relabel frozen exploration buffers with pick-and-place reward, train IQL or SAC offline, plot",
    ),
    "push": ("cli.push", "upload a trained steering head to the Hugging Face Hub"),
    "sweep": (
        "cli.sweep",
        "a grid of train or explore runs on Ray Tune (local or a cluster), resumable, with a results table",
    ),
    "plot": ("cli.plot", "the paper's figures and tables (PNG, SVG, Markdown, CSV) from run directories"),
    "export": ("cli.export", "write an exploration or DSRL run as a LeRobotDataset, optionally pushed to the Hub"),
    "make-test-policy": (
        "cli.make_test_policy",
        "write a tiny random LeRobot checkpoint (act, diffusion, pi0, ...) to try every command offline",
    ),
}


def build_parser() -> argparse.ArgumentParser:
    """Builds the top-level parser with every registered subcommand."""
    parser = argparse.ArgumentParser(
        prog="tacex-dsrl",
        description="Post-train frozen VLA policies with tactile curiosity (TacEx diffusion steering).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text)
        p.set_defaults(_module=module)
    return parser


def build_subcommand_parser(name: str) -> argparse.ArgumentParser:
    """Imports subcommand ``name``'s module and builds its parser with all its options.

    Args:
        name: A key of ``SUBCOMMANDS``.
    """
    module, help_text = SUBCOMMANDS[name]
    parser = argparse.ArgumentParser(prog=f"tacex-dsrl {name}", description=help_text)
    importlib.import_module(module).add_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Runs ``tacex-dsrl``; returns the process exit status.

    Bad input (a ``UserError``, or a missing file the user named) is printed
    as one sentence with exit status 2; any other exception is a bug and
    keeps its traceback.

    Args:
        argv: Arguments without the program name (default: ``sys.argv[1:]``).
    """
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in SUBCOMMANDS:
        # No subcommand, --help or an unknown name: the top-level parser answers (and exits on an error).
        parser = build_parser()
        parser.parse_args(argv)
        parser.print_help()
        return 0
    # The subcommand's own parser answers its --help, so it lists the subcommand's options.
    args = build_subcommand_parser(argv[0]).parse_args(argv[1:])
    try:
        return int(importlib.import_module(SUBCOMMANDS[argv[0]][0]).run(args) or 0)
    except (UserError, FileNotFoundError) as err:
        print(f"tacex-dsrl {argv[0]}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
