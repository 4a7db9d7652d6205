"""``tacex-dsrl train``: online diffusion steering of a frozen VLA on a tactile LIBERO task.

``tacex-dsrl train --task 58 --weights 1,1,0`` trains DSRL-TacEx with
omega_v = 1, omega_iota = 1, omega_z = 0 and the paper's hyperparameters.
``--variant dsrl-ppo`` trains the PPO steering baseline, ``--variant dppo`` fine-tunes
the VLA's action head with DPPO (``app.ppo``).
The work is ``app.train.train``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from typing import Any

from cli.eval import add_robustness_arguments
from tacex_dsrl.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the train options.

    Args:
        parser: The subcommand's parser.
    """
    from app.ppo import PPO_VARIANTS
    from app.train import DEFAULT_POLICY
    from policies.dsrl import EXPLORE_STEPS, VARIANTS
    from policies.noise import KINDS
    from tacex_dsrl.config import TrainConfig
    from tacex_dsrl.dsrl import DSRLConfig
    from tacex_dsrl.ppo import PPOConfig
    from tasks.libero_env import MAX_EPISODE_STEPS

    parser.add_argument("--task", required=True, help='tactile LIBERO-90 task: "58" or "libero_90/58"')
    parser.add_argument(
        "--variant",
        default=None,
        choices=[*VARIANTS, *PPO_VARIANTS],
        help=f"steering method: {', '.join([*VARIANTS, *PPO_VARIANTS])} "
        "(default: dsrl-tacex with --weights, else dsrl-sac; dsrl-ppo: PPO over the noise space)",
    )
    parser.add_argument("--weights", default=None, help='bonus weights "omega_v,omega_iota,omega_z", e.g. 1,1,0')
    parser.add_argument(
        "--policy",
        default=DEFAULT_POLICY,
        help=f"frozen VLA: Hub repo id or local directory (default: {DEFAULT_POLICY})",
    )
    parser.add_argument(
        "--steps",
        type=int,
        default=None,
        help=f"environment steps (default: {DSRLConfig.total_env_steps}, the paper's 5e5)",
    )
    parser.add_argument("--seed", type=int, default=None, help=f"run seed (default: {DSRLConfig.seed})")
    parser.add_argument("--out", default=None, help="run directory (default: runs/<variant>-<task>-seed<S>)")
    parser.add_argument(
        "--resume", default=None, metavar="DIR", help="continue the run in DIR from its last checkpoint"
    )
    parser.add_argument(
        "--eval-every", type=int, default=None, help=f"env steps between evaluations (default: {DSRLConfig.eval_every})"
    )
    parser.add_argument(
        "--eval-episodes", type=int, default=None, help=f"episodes per evaluation (default: {DSRLConfig.eval_episodes})"
    )
    parser.add_argument(
        "--checkpoint-every", type=int, default=None, help="env steps between checkpoints (default: --eval-every)"
    )
    parser.add_argument("--noise", default="tiled", choices=list(KINDS), help="noise action space")
    parser.add_argument(
        "--explore-steps",
        type=int,
        default=None,
        help=f"explore-then-exploit: reward-free env steps (default: {EXPLORE_STEPS})",
    )
    parser.add_argument("--batch-size", type=int, default=None, help=f"override the paper's {TrainConfig.batch_size}")
    parser.add_argument(
        "--utd", type=int, default=None, help=f"override the paper's {TrainConfig.utd} gradient steps per transition"
    )
    parser.add_argument(
        "--warmup", type=int, default=None, help=f"override the paper's {TrainConfig.warmup_steps} warm-up env steps"
    )
    parser.add_argument(
        "--rollout-queries",
        type=int,
        default=None,
        help=f"dsrl-ppo, dppo: queries per rollout (default: the paper's {PPOConfig.queries_per_rollout})",
    )
    parser.add_argument(
        "--dppo-scope",
        default=None,
        help="dppo: which VLA parameters train: action_out_proj (default), action_projections, action_expert, all",
    )
    parser.add_argument(
        "--max-episode-steps", type=int, default=None, help=f"episode truncation (default: {MAX_EPISODE_STEPS})"
    )
    parser.add_argument(
        "--device",
        default="auto",
        help="torch device: auto (CUDA when available, else cpu), cpu, cuda, cuda:N (default: auto)",
    )
    parser.add_argument("--tokenizer", default=None, help="local tokenizer directory for the VLA (offline use)")
    parser.add_argument(
        "--num-envs",
        type=int,
        default=None,
        metavar="N",
        help="SAC-family variants: envs stepped in parallel, each in its own worker process, in episode rounds; "
        "their queries decoded in one batch, the chunks run while the learner updates "
        f"(default: {DSRLConfig.num_envs})",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_robustness_arguments(parser)


def request_from_args(args: argparse.Namespace):
    """The (TrainRequest, learner settings, DSRLConfig) the options describe; ``--weights`` is parsed here, once.

    The learner settings are a ``LearnerConfig`` (SAC variants), a ``PPOConfig`` (dsrl-ppo) or an
    ``app.ppo.DPPOSettings`` (dppo).

    Args:
        args: Parsed options.

    Raises:
        UserError: Malformed weights, or a value a config dataclass refuses.
    """
    from app.ppo import PPO_VARIANTS
    from app.train import TrainRequest
    from tacex_dsrl.config import LearnerConfig
    from tacex_dsrl.dsrl import DSRLConfig
    from tacex_dsrl.ppo import PPOConfig
    from tacex_dsrl.weights import parse_weights

    given = lambda pairs: {k: v for k, v in pairs if v is not None}  # noqa: E731  (None: the dataclass default)
    weights = None if args.weights is None else parse_weights(args.weights)
    variant = args.variant or ("dsrl-tacex" if weights is not None else "dsrl-sac")
    req = TrainRequest(
        task=args.task,
        variant=variant,
        weights=weights,
        policy=args.policy,
        out=args.resume or args.out,
        resume=args.resume is not None,
        noise=args.noise,
        tokenizer=args.tokenizer,
        max_episode_steps=args.max_episode_steps,
        tactile_noise=args.tactile_noise,
        max_contact_force=args.max_contact_force,
        **given([("explore_steps", args.explore_steps)]),
    )
    train = given([("batch_size", args.batch_size), ("utd", args.utd), ("warmup_steps", args.warmup)])
    cfg: Any  # LearnerConfig (SAC variants), PPOConfig (dsrl-ppo) or app.ppo.DPPOSettings (dppo)
    if variant in PPO_VARIANTS:
        if train:
            raise UserError(
                f"--variant {variant} takes no --batch-size, --utd or --warmup (DSRL-SAC options); "
                "its rollout size is --rollout-queries"
            )
        if variant == "dppo":
            from app.ppo import DPPOSettings
            from policies.dppo import dppo_config

            cfg = DPPOSettings(
                dppo_config(**given([("scope", args.dppo_scope)])),
                **given([("queries_per_rollout", args.rollout_queries)]),
            )
        else:
            cfg = PPOConfig(**given([("queries_per_rollout", args.rollout_queries)]))  # PPOConfig checks the value
    elif args.rollout_queries is not None:
        raise UserError(
            f"--rollout-queries is an option of dsrl-ppo and dppo; --variant {variant} takes --batch-size, "
            "--utd, --warmup"
        )
    if args.dppo_scope is not None and variant != "dppo":
        raise UserError(f"--dppo-scope is a dppo option; --variant {variant} fine-tunes nothing of the VLA")
    if variant not in PPO_VARIANTS:
        sac = LearnerConfig()
        cfg = dataclasses.replace(sac, train=dataclasses.replace(sac.train, **train))  # TrainConfig checks the values
    run = DSRLConfig(
        **given(
            [
                ("total_env_steps", args.steps),
                ("eval_every", args.eval_every),
                ("eval_episodes", args.eval_episodes),
                ("seed", args.seed),
                ("num_envs", args.num_envs),
            ]
        ),
        device=args.device,
    )
    return req, cfg, dataclasses.replace(run, checkpoint_every=args.checkpoint_every or run.eval_every)


def run(args: argparse.Namespace) -> int:
    """Trains; prints the run's summary figures; returns the exit status.

    Args:
        args: Parsed options.
    """
    from app.train import run_dir, train
    from tacex_dsrl.dsrl import TrainingDiverged

    req, cfg, run_cfg = request_from_args(args)
    try:
        summary = train(req, cfg, run_cfg, progress=not args.no_progress)
    except TrainingDiverged as err:  # not bad input, but its sentence (the last good checkpoint) is all the user needs
        raise UserError(str(err)) from None
    figures = {
        k: summary[k] for k in ("final_return", "normalized_auc", "final_success_rate", "env_steps", "gradient_steps")
    }
    out = run_dir(req, run_cfg)
    print(json.dumps(figures))
    output = f"fine-tuned policy: {out}/policy" if req.variant == "dppo" else f"steering head: {out}/steering_head"
    print(f"run directory: {out} ({output})")
    return 0
