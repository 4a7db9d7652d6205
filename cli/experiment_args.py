"""Options shared by ``tacex-dsrl explore`` and ``tacex-dsrl offline``."""

from __future__ import annotations

import argparse
from pathlib import Path

from cli.eval import add_robustness_arguments
from tacex_dsrl.errors import UserError


def add_selection_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds --preset, --out and the scene / variant / seed / size overrides.

    Args:
        parser: The subcommand's parser.
    """
    from app.explore import Selection
    from tacex_dsrl.config import AGGREGATIONS, BONUS_MODES
    from tacex_dsrl.explore_experiment import OFFLINE_LEARNERS
    from tasks import EXPLORE_SCENES

    parser.add_argument(
        "--preset",
        default=Selection.preset,
        help="experiment sizes: short (the main job, minutes), cpu (the CPU-scale result, tens of "
        "minutes per run, resumable) or paper (the authors' sizes, a GPU job) "
        f"(default: {Selection.preset})",
    )
    parser.add_argument("--out", type=Path, default=None, help="output root (default: runs/explore-<preset>)")
    parser.add_argument(
        "--scenes", default=None, help=f"comma list of scenes: {', '.join(EXPLORE_SCENES)} (default: the preset's)"
    )
    parser.add_argument(
        "--variants",
        default=None,
        help="semicolon list of variants: weights like 0,1,0, random, drq (default: the preset's)",
    )
    parser.add_argument("--seeds", default=None, help="comma list of seeds (default: the preset's)")
    parser.add_argument("--steps", type=int, default=None, help="exploration env steps per run (default: the preset's)")
    parser.add_argument("--offline-updates", type=int, default=None, help="offline updates (default: the preset's)")
    parser.add_argument(
        "--offline-learner",
        default=None,
        help=f"the offline phase's learner: {' or '.join(OFFLINE_LEARNERS)} (cpu preset: iql; paper: sac) "
        "(default: the preset's)",
    )
    parser.add_argument(
        "--keep-buffers",
        action="store_true",
        help="keep each run's buffer.safetensors after its offline phase (default: the preset's)",
    )
    parser.add_argument(
        "--bonus",
        choices=BONUS_MODES,
        default=None,
        help="intrinsic: the z-scored information gain is the SAC reward (the authors' explorer); "
        "maxinfo: eq. (4), lambda times it in the critic target and actor (default: the preset's)",
    )
    parser.add_argument(
        "--aggregation",
        choices=AGGREGATIONS,
        default=None,
        help="how sigma is aggregated per modality: norm (eq. 4) or log_ratio (the authors') (default: the preset's)",
    )
    parser.add_argument(
        "--threads", type=int, default=Selection.threads, help=f"torch CPU threads (default: {Selection.threads})"
    )
    add_robustness_arguments(parser)


def selection(args: argparse.Namespace):
    """The ``app.explore.Selection`` the options ask for (lists split here, checked there).

    Args:
        args: Parsed options.

    Raises:
        UserError: A malformed seed list, or a selection ``app.explore`` refuses.
    """
    from app.explore import Selection

    split = lambda text, sep: None if text is None else tuple(s.strip() for s in text.split(sep))  # noqa: E731
    try:
        seeds = None if args.seeds is None else tuple(int(s) for s in args.seeds.split(","))
    except ValueError:
        raise UserError(f"--seeds {args.seeds!r} is not a comma list of integers, e.g. 0,1,2") from None
    return Selection(
        preset=args.preset,
        out=args.out,
        scenes=split(args.scenes, ","),
        variants=split(args.variants, ";"),
        seeds=seeds,
        steps=args.steps,
        offline_updates=args.offline_updates,
        offline_learner=getattr(args, "offline_learner", None),
        keep_buffers=getattr(args, "keep_buffers", False),
        bonus=args.bonus,
        aggregation=args.aggregation,
        threads=args.threads,
        tactile_noise=getattr(args, "tactile_noise", None),
        max_contact_force=getattr(args, "max_contact_force", None),
        num_envs=getattr(args, "num_envs", None),
    )


def print_summary(root: Path, plots: list[Path]) -> None:
    """Prints the experiment's table and its plot paths.

    Args:
        root: The experiment root (holding table.md).
        plots: The plot files written.
    """
    print((Path(root) / "table.md").read_text())
    for path in plots:
        print(f"plot: {path}")
