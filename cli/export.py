"""``tacex-dsrl export``: an exploration buffer or a DSRL run's replay as a LeRobotDataset, optionally pushed.

``tacex-dsrl export --run DIR --out DATASET_DIR [--repo-id USER/NAME --push --dry-run --videos]``; for a DSRL
run, ``--episodes K [--seed S]`` rolls its steering head out and writes every executed env step instead of its
replay's chunk transitions.
The work is ``app.export.export``; the features are listed in ``policies.export``.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the export options.

    Args:
        parser: The subcommand's parser.
    """
    parser.add_argument(
        "--run",
        type=Path,
        required=True,
        help="exploration run directory (or its buffer.safetensors), or a DSRL training run directory",
    )
    parser.add_argument("--out", type=Path, required=True, help="new directory for the LeRobotDataset")
    parser.add_argument(
        "--repo-id", default=None, help="dataset id USER/NAME (default local/<out name>); needed for --push"
    )
    parser.add_argument(
        "--push",
        action="store_true",
        help="upload the dataset to the Hub as a dataset repo (token from HF_TOKEN or the stored login)",
    )
    parser.add_argument("--dry-run", action="store_true", help="with --push: list the files that would be uploaded")
    parser.add_argument("--videos", action="store_true", help="store camera frames as MP4 video instead of PNG")
    parser.add_argument(
        "--episodes",
        type=int,
        default=None,
        metavar="K",
        help="DSRL runs: roll the trained steering head out through its frozen VLA on the run's task for K "
        "episodes and write every executed env step (default: export the replay's chunk transitions)",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="with --episodes: first reset seed (episode i uses seed + i; default: 0)"
    )
    parser.add_argument(
        "--device",
        default="auto",
        help="with --episodes: torch device of the VLA and head (auto: CUDA when available, else cpu)",
    )


def request_from_args(args: argparse.Namespace):
    """The ``app.export.ExportRequest`` the options describe.

    Args:
        args: Parsed options.
    """
    from app.export import ExportRequest

    return ExportRequest(
        run=args.run,
        out=args.out,
        repo_id=args.repo_id,
        push=args.push,
        dry_run=args.dry_run,
        videos=args.videos,
        episodes=args.episodes,
        seed=args.seed,
        device=args.device,
    )


def run(args: argparse.Namespace) -> int:
    """Exports (and pushes or dry-runs); prints one line per action; returns the exit status.

    Args:
        args: Parsed options.
    """
    from app.export import export

    result = export(request_from_args(args))
    relabelled = ", rewards relabelled with its scene's pick-and-place task" if result.relabelled else ""
    print(
        f"wrote {result.frames} {result.kind} in {result.episodes} episodes at {result.fps} fps to {result.root} "
        f"({result.repo_id}){relabelled}"
    )
    if result.successes is not None:
        print(
            f"rolled out {result.episodes} episodes of the steering head: {result.successes} successful, "
            f"env steps {result.episode_steps}"
        )
    if result.files:
        sizes = ", ".join(f"{p.relative_to(result.root)} ({p.stat().st_size:,} bytes)" for p in result.files)
        print(f"would upload to {args.repo_id}: {sizes}")
    elif result.url:
        print(f"uploaded dataset {result.root} to {result.url}")
    return 0
