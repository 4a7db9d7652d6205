"""``tacex-dsrl train``: online diffusion steering of a frozen VLA on a tactile LIBERO task.

``tacex-dsrl train --task 58 --weights 1,1,0`` trains DSRL-TacEx with
omega_v = 1, omega_iota = 1, omega_z = 0 and the paper's hyperparameters.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

from tacex_dsrl.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the train options.

    Args:
        parser: The subcommand's parser.
    """
    from policies.dsrl import VARIANTS
    from policies.training import DEFAULT_POLICY

    parser.add_argument("--task", required=True, help='tactile LIBERO-90 task: "58" or "libero_90/58"')
    parser.add_argument("--variant", default=None, choices=list(VARIANTS),
                        help="steering method (default: dsrl-tacex with --weights, else dsrl-sac)")
    parser.add_argument("--weights", default=None, help='bonus weights "omega_v,omega_iota,omega_z", e.g. 1,1,0')
    parser.add_argument("--policy", default=DEFAULT_POLICY, help=f"frozen VLA: Hub repo id or local directory (default: {DEFAULT_POLICY})")
    parser.add_argument("--steps", type=int, default=500_000, help="environment steps (paper: 5e5)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None, help="run directory (default: runs/<variant>-<task>-seed<S>)")
    parser.add_argument("--resume", default=None, metavar="DIR", help="continue the run in DIR from its last checkpoint")
    parser.add_argument("--eval-every", type=int, default=10_000, help="env steps between evaluations")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--checkpoint-every", type=int, default=None, help="env steps between checkpoints (default: --eval-every)")
    parser.add_argument("--noise", default="tiled", choices=["tiled", "full"], help="noise action space")
    parser.add_argument("--explore-steps", type=int, default=100_000, help="explore-then-exploit: reward-free env steps")
    parser.add_argument("--batch-size", type=int, default=None, help="override the paper's 256")
    parser.add_argument("--utd", type=int, default=None, help="override the paper's 20 gradient steps per transition")
    parser.add_argument("--warmup", type=int, default=None, help="override the paper's 500 warm-up env steps")
    parser.add_argument("--max-episode-steps", type=int, default=None, help="episode truncation (default: 400)")
    parser.add_argument("--device", default="auto",
                        help="torch device: auto (CUDA when available, else cpu), cpu, cuda, cuda:N (default: auto)")
    parser.add_argument("--tokenizer", default=None, help="local tokenizer directory for the VLA (offline use)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def request_from_args(args: argparse.Namespace):
    """The (TrainRequest, LearnerConfig, DSRLConfig) the options describe.

    Args:
        args: Parsed options.
    """
    from policies.training import TrainRequest
    from tacex_dsrl.config import LearnerConfig
    from tacex_dsrl.dsrl import DSRLConfig

    variant = args.variant or ("dsrl-tacex" if args.weights else "dsrl-sac")
    out = args.resume or args.out or f"runs/{variant}-libero_90-{str(args.task).rpartition('/')[2]}-seed{args.seed}"
    req = TrainRequest(task=args.task, variant=variant, weights=args.weights, policy=args.policy, out=out,
                       resume=args.resume is not None, noise=args.noise, tokenizer=args.tokenizer,
                       explore_steps=args.explore_steps, max_episode_steps=args.max_episode_steps)
    cfg = LearnerConfig()
    overrides = {k: v for k, v in (("batch_size", args.batch_size), ("utd", args.utd), ("warmup_steps", args.warmup)) if v is not None}
    if any(v is not None and v < (0 if k == "warmup_steps" else 1) for k, v in overrides.items()):
        raise UserError(f"--batch-size and --utd must be >= 1 and --warmup >= 0; got {overrides}")
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, **overrides))
    if args.steps < 1 or args.eval_every < 1 or args.eval_episodes < 1:
        raise UserError(f"--steps, --eval-every and --eval-episodes must be >= 1; got {args.steps}, {args.eval_every}, {args.eval_episodes}")
    run = DSRLConfig(total_env_steps=args.steps, eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                     checkpoint_every=args.checkpoint_every or args.eval_every, seed=args.seed, device=args.device)
    return req, cfg, run


def run(args: argparse.Namespace) -> int:
    """Trains; prints the run's summary figures; returns the exit status.

    Args:
        args: Parsed options.
    """
    from policies.training import train
    from tacex_dsrl.dsrl import TrainingDiverged

    req, cfg, run_cfg = request_from_args(args)
    try:
        summary = train(req, cfg, run_cfg, progress=not args.no_progress)
    except TrainingDiverged as err:  # not bad input, but its sentence (the last good checkpoint) is all the user needs
        raise UserError(str(err)) from None
    figures = {k: summary[k] for k in ("final_return", "normalized_auc", "final_success_rate", "env_steps", "gradient_steps")}
    print(json.dumps(figures))
    print(f"run directory: {req.out} (steering head: {req.out}/steering_head)")
    return 0
