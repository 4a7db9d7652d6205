"""Entry point of the ``tacex-dsrl`` command.

Each subcommand lives in its own module ``cli/<name>.py`` exposing
``add_arguments(parser)`` and ``run(args) -> int``; modules are imported only
when their subcommand runs, so ``tacex-dsrl --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "train": ("cli.train", "train a steering head on a tactile LIBERO task (DSRL, TacEx bonus, baselines)"),
    "eval": ("cli.eval", "success rate of a LeRobot VLA on a tactile LIBERO task, Gaussian or steered noise"),
    "explore": ("cli.explore", "reward-free TacEx exploration runs (and random / DrQ baselines) in the exploration scenes"),
    "offline": ("cli.offline", "relabel frozen exploration buffers with pick-and-place reward, train SAC offline, plot"),
    "push": ("cli.push", "upload a trained steering head to the Hugging Face Hub"),
}


class UserError(Exception):
    """Bad input from the user: printed as one sentence, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    """Builds the top-level parser with every registered subcommand."""
    parser = argparse.ArgumentParser(
        prog="tacex-dsrl", description="Post-train frozen VLA policies with tactile curiosity (TacEx diffusion steering).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text)
        p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Runs ``tacex-dsrl``; returns the process exit status.

    Args:
        argv: Arguments without the program name (default: ``sys.argv[1:]``).
    """
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser()
    # Parse the command name first, then let its module add its own options.
    known, _ = parser.parse_known_args(argv)
    if known.command is None:
        parser.print_help()
        return 0
    module = importlib.import_module(known._module)
    sub_parser = argparse.ArgumentParser(prog=f"tacex-dsrl {known.command}")
    module.add_arguments(sub_parser)
    args = sub_parser.parse_args(argv[1:])
    try:
        return int(module.run(args) or 0)
    except (UserError, ValueError, FileNotFoundError) as err:
        print(f"tacex-dsrl {known.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
