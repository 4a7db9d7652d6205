"""``tacex-dsrl eval``: success rate of any LeRobot policy on a tactile LIBERO task.

Noise-sampling policies (π0, π0.5, SmolVLA, DDIM Diffusion) run from Gaussian
noise or a trained steering head; every other type (ACT, DDPM Diffusion,
VQ-BeT, π0-FAST, ...) through its own ``select_action``. Prints the success
rate with its standard error and writes a JSON summary (and, with
``--video``, an MP4 of one episode at ``--video-size``). ``--task all``
evaluates the paper's eight tasks and prints and writes one table. The work
is ``app.evaluate.run`` / ``app.evaluate.run_all``.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the eval options.

    Args:
        parser: The subcommand's parser.
    """
    from app.evaluate import VIDEO_SIZE
    from policies.evaluation import EvalConfig
    from tasks.libero_env import MAX_EPISODE_STEPS

    parser.add_argument("--policy", required=True, help="LeRobot checkpoint: Hub repo id or local directory")
    parser.add_argument(
        "--task",
        required=True,
        help='tactile LIBERO-90 task: "58" or "libero_90/58", or "all" (the paper\'s eight, one table)',
    )
    parser.add_argument(
        "--steering-head", default=None, help="steering head directory or repo id (default: Gaussian noise)"
    )
    parser.add_argument(
        "--episodes", type=int, default=EvalConfig.episodes, help=f"number of episodes (default: {EvalConfig.episodes})"
    )
    parser.add_argument(
        "--seed", type=int, default=EvalConfig.seed, help=f"episode i resets with seed + i (default: {EvalConfig.seed})"
    )
    parser.add_argument(
        "--query-frequency",
        type=int,
        default=EvalConfig.query_frequency,
        help=f"actions executed per chunk (paper: {EvalConfig.query_frequency})",
    )
    parser.add_argument(
        "--max-episode-steps", type=int, default=None, help=f"episode truncation (default: {MAX_EPISODE_STEPS})"
    )
    parser.add_argument("--max-steps", type=int, dest="max_episode_steps", help=argparse.SUPPRESS)  # its old name
    parser.add_argument("--image-size", type=int, default=None, help="camera size (default: the policy's image size)")
    parser.add_argument(
        "--device",
        default="auto",
        help="torch device: auto (CUDA when available, else cpu), cpu, cuda, cuda:N (default: auto)",
    )
    parser.add_argument(
        "--tokenizer", default=None, help="local tokenizer directory replacing the checkpoint's (offline use)"
    )
    parser.add_argument(
        "--output", type=Path, default=None, help="JSON summary path (default: runs/eval/<task>-seed<S>.json)"
    )
    parser.add_argument("--video", type=Path, default=None, help="write an MP4 of the first episode here")
    parser.add_argument(
        "--video-size",
        type=int,
        default=VIDEO_SIZE,
        help=f"side in pixels of the video's frames, rendered apart from the policy's images (default: {VIDEO_SIZE})",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace an existing summary or video")
    parser.add_argument(
        "--num-envs",
        type=int,
        default=1,
        metavar="N",
        help="episodes at a time, each env in its own worker process, their queries decoded in one batch "
        "(steerable policies; the results are those of one env) (default: 1)",
    )
    parser.add_argument(
        "--camera-map",
        default=None,
        metavar="FEATURE=CAMERA,...",
        help="which env camera (image, wrist; 'none' leaves it empty) feeds each of the policy's "
        "image features, overriding the automatic mapping",
    )
    add_robustness_arguments(parser)


def add_robustness_arguments(parser: argparse.ArgumentParser, cap: bool = True) -> None:
    """Adds ``--tactile-noise SPEC`` and (with ``cap``) ``--max-contact-force NEWTONS``.

    Args:
        parser: A train, eval or explore parser.
        cap: Add ``--max-contact-force`` too.
    """
    from tasks.safety import OPEN_STEP
    from tasks.tactile_noise import SPEC_HELP

    parser.add_argument(
        "--tactile-noise",
        default=None,
        metavar="SPEC",
        help=f"corrupt the tactile sensor the policy sees: {SPEC_HELP} (default: a clean sensor)",
    )
    if cap:
        parser.add_argument(
            "--max-contact-force",
            type=float,
            default=None,
            metavar="NEWTONS",
            help="safety cap on the summed normal pad force (and any taxel's force): above it the "
            f"arm holds position and the gripper opens by {OPEN_STEP:g} of its command range "
            "(default: no cap)",
        )


def request_from_args(args: argparse.Namespace):
    """The ``app.evaluate.EvalRequest`` the options describe.

    Args:
        args: Parsed options.
    """
    from app.evaluate import EvalRequest
    from policies.evaluation import EvalConfig

    cfg = EvalConfig(
        episodes=args.episodes, seed=args.seed, query_frequency=args.query_frequency, video_size=args.video_size
    )
    return EvalRequest(
        policy=args.policy,
        task=args.task,
        cfg=cfg,
        steering_head=args.steering_head,
        max_episode_steps=args.max_episode_steps,
        image_size=args.image_size,
        device=args.device,
        tokenizer=args.tokenizer,
        output=args.output,
        video=args.video,
        overwrite=args.overwrite,
        camera_map=args.camera_map,
        tactile_noise=args.tactile_noise,
        max_contact_force=args.max_contact_force,
        num_envs=args.num_envs,
    )


def run(args: argparse.Namespace) -> int:
    """Runs the evaluation; returns the exit status.

    Args:
        args: Parsed options.
    """
    from app.evaluate import format_table, is_all, run_all
    from app.evaluate import run as evaluate

    req = request_from_args(args)
    if is_all(req.task):
        table, table_json, table_md = run_all(req)
        print(format_table(table), end="")
        print(f"table: {table_md} and {table_json} (per-task summaries beside them)")
        return 0
    summary, output = evaluate(req)
    noise = f"steering head {args.steering_head}" if args.steering_head else "Gaussian noise"
    print(
        f"{summary.task} with {summary.policy} ({noise}): success rate {summary.success_rate:.3f} "
        f"± {summary.success_stderr:.3f} (standard error, {summary.successes}/{summary.episodes} episodes)"
    )
    print(f"summary: {output}" + (f"\nvideo: {args.video}" if args.video else ""))
    return 0
