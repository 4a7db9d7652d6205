"""``tacex-dsrl eval``: success rate of a LeRobot VLA on a tactile LIBERO task.

Gaussian noise (the base policy) or a trained steering head; prints the
success rate with its standard error and writes a JSON summary (and, with
``--video``, an MP4 of one episode).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tacex_dsrl.errors import UserError, user_input


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the eval options.

    Args:
        parser: The subcommand's parser.
    """
    parser.add_argument("--policy", required=True, help="LeRobot checkpoint: Hub repo id or local directory")
    parser.add_argument("--task", required=True, help='tactile LIBERO-90 task: "58" or "libero_90/58"')
    parser.add_argument("--steering-head", default=None, help="steering head directory or repo id (default: Gaussian noise)")
    parser.add_argument("--episodes", type=int, default=10, help="number of episodes (default: 10)")
    parser.add_argument("--seed", type=int, default=0, help="episode i resets with seed + i (default: 0)")
    parser.add_argument("--query-frequency", type=int, default=20, help="actions executed per chunk (paper: 20)")
    parser.add_argument("--max-episode-steps", type=int, default=None, help="episode truncation (default: 400)")
    parser.add_argument("--max-steps", type=int, dest="max_episode_steps", help=argparse.SUPPRESS)  # its old name
    parser.add_argument("--image-size", type=int, default=None, help="camera size (default: the policy's image size)")
    parser.add_argument("--device", default="auto",
                        help="torch device: auto (CUDA when available, else cpu), cpu, cuda, cuda:N (default: auto)")
    parser.add_argument("--tokenizer", default=None, help="local tokenizer directory replacing the checkpoint's (offline use)")
    parser.add_argument("--output", type=Path, default=None, help="JSON summary path (default: runs/eval/<task>-seed<S>.json)")
    parser.add_argument("--video", type=Path, default=None, help="write an MP4 of the first episode here")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing summary or video")


def run(args: argparse.Namespace) -> int:
    """Runs the evaluation; returns the exit status.

    Args:
        args: Parsed options.
    """
    import tasks
    from policies.evaluation import EvalConfig, evaluate_on_task

    with user_input():
        task_id = tasks.parse_task_name(args.task)
    output = args.output or Path("runs") / "eval" / f"libero_90-{task_id}-seed{args.seed}.json"
    for path in (output, args.video):
        if path is not None and path.exists() and not args.overwrite:
            raise UserError(f"{str(path)!r} exists; pass --overwrite to replace it, or another path")
    cfg = EvalConfig(episodes=args.episodes, seed=args.seed, query_frequency=args.query_frequency)
    summary = evaluate_on_task(
        args.policy, task_id, cfg, steering_head=args.steering_head, max_episode_steps=args.max_episode_steps,
        image_size=args.image_size, device=args.device, tokenizer=args.tokenizer, video=args.video,
    )
    summary.write_json(output)
    noise = f"steering head {args.steering_head}" if args.steering_head else "Gaussian noise"
    print(
        f"{summary.task} with {summary.policy} ({noise}): success rate {summary.success_rate:.3f} "
        f"± {summary.success_stderr:.3f} (standard error, {summary.successes}/{summary.episodes} episodes)"
    )
    print(f"summary: {output}" + (f"\nvideo: {args.video}" if args.video else ""))
    return 0
