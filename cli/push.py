"""``tacex-dsrl push``: upload a trained steering head to the Hugging Face Hub.

The head is loaded (and so checked) from the run, re-saved to a temporary
folder as config.json + model.safetensors + README.md, and that folder is
uploaded. The token comes from HF_TOKEN or the stored login; it is never printed.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from tacex_dsrl.errors import UserError, user_input


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Adds the push options.

    Args:
        parser: The subcommand's parser.
    """
    parser.add_argument("--run", type=Path, required=True, help="run directory (or steering head directory)")
    parser.add_argument("--repo-id", required=True, help="target Hub model repo, USER/NAME")
    parser.add_argument("--private", action="store_true", help="create the repo private")
    parser.add_argument("--dry-run", action="store_true", help="list the files that would be uploaded; upload nothing")


def run(args: argparse.Namespace) -> int:
    """Uploads (or, with --dry-run, lists) the steering head files.

    Args:
        args: Parsed options.
    """
    from policies.hub import REPO_ID, push_steering_head, stage_steering_head

    if args.dry_run:
        if not REPO_ID.match(args.repo_id):
            raise UserError(f"--repo-id {args.repo_id!r} is not of the form owner/name")
        with tempfile.TemporaryDirectory(prefix="tacex-push-") as staging, user_input():
            files = stage_steering_head(args.run, staging)
            sizes = ", ".join(f"{f.name} ({f.stat().st_size:,} bytes)" for f in files)
        print(f"would upload to {args.repo_id}: {sizes}")
        return 0
    with user_input():  # a bad repo id, an unreadable head, or the Hub refusing the upload
        url = push_steering_head(args.run, args.repo_id, private=args.private)
    print(f"uploaded steering head from {args.run} to {url}")
    return 0
