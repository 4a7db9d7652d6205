"""``tacex-dsrl sweep``: a grid of train or explore runs on Ray Tune, resumable, with a results table.

``tacex-dsrl sweep train --tasks 58,59 --variants dsrl-tacex,dsrl-sac --seeds 0,1,2
--set run.total_env_steps=100000 --set learner.train.utd=10,20`` runs 24 trials, one
run directory each under ``--out``; run it again to continue (finished trials are
skipped, stopped ones resume from their checkpoint). ``--address`` sends the trials
to a Ray cluster. The work is ``app.sweep.sweep``.
"""

from __future__ import annotations

import argparse


def _list(text: str) -> tuple[str, ...]:
    return tuple(x.strip() for x in text.split(",") if x.strip())


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the sweep options.

    Args:
        parser: The subcommand's parser.
    """
    from app.sweep import KINDS, SweepRequest

    d = SweepRequest()
    parser.add_argument(
        "kind",
        choices=list(KINDS),
        help="train: DSRL on tactile LIBERO tasks (app.train); explore: exploration scenes (app.explore)",
    )
    parser.add_argument(
        "--tasks",
        required=True,
        help='comma-separated: LIBERO-90 task ids for train ("58,59"), scene names for explore ("single,multi")',
    )
    parser.add_argument(
        "--variants",
        required=True,
        help='train: steering methods ("dsrl-tacex,dsrl-sac,dsrl-ppo,dppo"); explore: semicolon-separated '
        '("0,1,0;random;drq")',
    )
    parser.add_argument("--seeds", default="0", help="comma-separated run seeds (default: 0)")
    parser.add_argument(
        "--weights",
        default=None,
        help='train: semicolon-separated bonus weights crossed with the variants ("1,1,0;0,1,0")',
    )
    parser.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=V1[,V2...]",
        help="a config field, one value or a grid axis; train: request.*, learner.*, run.* as in a "
        "run's config.json (run.total_env_steps=1000, learner.train.utd=2,4); explore: the "
        "preset's ExperimentConfig fields (steps=4000, learner.dynamics.aggregation=norm)",
    )
    parser.add_argument(
        "--preset", default=d.preset, help=f"explore: the preset the --set values change (default: {d.preset})"
    )
    parser.add_argument("--out", default=str(d.out), help=f"sweep root (default: {d.out})")
    parser.add_argument(
        "--address",
        default=None,
        help="Ray cluster address (default: a local Ray instance); --out must then be on storage every node shares",
    )
    parser.add_argument(
        "--cpus-per-trial",
        type=float,
        default=d.cpus_per_trial,
        help=f"CPUs per trial, also its torch threads (default: {d.cpus_per_trial:g})",
    )
    parser.add_argument(
        "--gpus-per-trial",
        type=float,
        default=d.gpus_per_trial,
        help=f"GPUs per trial (default: {d.gpus_per_trial:g}); train trials then run on CUDA",
    )
    parser.add_argument(
        "--max-failures",
        type=int,
        default=d.max_failures,
        help=f"restarts of a failed or killed trial, each from its last checkpoint (default: {d.max_failures})",
    )
    parser.add_argument("--max-concurrent", type=int, default=None, help="trials at once (default: as resources allow)")
    parser.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray instance (default: all)")
    parser.add_argument("--no-plots", action="store_true", help="no figures under <out>/plots at the end")


def request_from_args(args: argparse.Namespace):
    """The `app.sweep.SweepRequest` the options describe.

    Args:
        args: Parsed options.

    Raises:
        UserError: A malformed list, ``--set`` or seed.
    """
    from pathlib import Path

    from app.sweep import SweepRequest, parse_set
    from tacex_dsrl.errors import UserError

    try:
        seeds = tuple(int(s) for s in _list(args.seeds))
    except ValueError:
        raise UserError(f"--seeds must be comma-separated integers, got {args.seeds!r}") from None
    split = (lambda t: tuple(x.strip() for x in t.split(";") if x.strip())) if args.kind == "explore" else _list
    weights = (None,) if args.weights is None else tuple(w.strip() for w in args.weights.split(";") if w.strip())
    return SweepRequest(
        kind=args.kind,
        tasks=_list(args.tasks),
        variants=split(args.variants),
        seeds=seeds,
        sets=tuple(parse_set(s) for s in args.sets),
        weights=weights,
        preset=args.preset,
        out=Path(args.out),
        address=args.address,
        cpus_per_trial=args.cpus_per_trial,
        gpus_per_trial=args.gpus_per_trial,
        max_failures=args.max_failures,
        max_concurrent=args.max_concurrent,
        num_cpus=args.num_cpus,
        plots=not args.no_plots,
    )


def run(args: argparse.Namespace) -> int:
    """Runs the sweep; prints the results table; returns 0, or 1 when a trial failed.

    Args:
        args: Parsed options.
    """
    from app.sweep import sweep

    req = request_from_args(args)
    rows = sweep(req)
    print((req.out / "results.md").read_text())
    return 1 if any(r["status"].startswith("failed") for r in rows) else 0
