"""Finding pretrained files: a local directory, or a Hugging Face Hub repo id.

Everything is loaded from a local directory; a repo id is first fetched with
``huggingface_hub.snapshot_download`` (safe file types only), so a Hub
checkpoint and a local one go through the same code afterwards.
"""

from __future__ import annotations

import re
from pathlib import Path

REPO_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*/[A-Za-z0-9][A-Za-z0-9_.-]*$")
# Only JSON configs, safetensors weights and text cards are fetched: nothing to unpickle.
SAFE_PATTERNS = ("*.json", "*.safetensors", "*.md", "*.txt", "*.model")


class HubUnavailableError(FileNotFoundError):
    """A repo id could not be fetched (no network, unknown repo, or no access)."""


def resolve_pretrained(name_or_path: str | Path, required: tuple[str, ...], what: str) -> Path:
    """Returns a local directory holding ``required`` files for a directory or repo id.

    Args:
        name_or_path: A local directory, or a Hub repo id ``owner/name``.
        required: File names the directory must contain (e.g. ``config.json``).
        what: What is being loaded, for error messages (``"policy"``).

    Raises:
        FileNotFoundError: A local directory lacks a required file, or the name
            is neither a directory nor a repo id.
        HubUnavailableError: The repo id could not be downloaded.
    """
    text = str(name_or_path)
    path = Path(text).expanduser()
    if path.exists() or not REPO_ID.match(text):
        if not path.is_dir():
            raise FileNotFoundError(
                f"{what} {text!r} is neither a local directory nor a Hub repo id of the form owner/name"
            )
        _check_files(path, required, what)
        return path
    local = Path(_download(text, what))
    _check_files(local, required, what)
    return local


def _download(repo_id: str, what: str) -> str:
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import HfHubHTTPError

    try:
        return snapshot_download(repo_id, allow_patterns=list(SAFE_PATTERNS))
    except (OSError, HfHubHTTPError, ValueError) as err:
        reason = type(err).__name__
        raise HubUnavailableError(
            f"{what} {repo_id!r} is not a local directory and could not be downloaded from the Hugging Face Hub "
            f"({reason}: no network access, or no such repo); pass the path of a local directory holding it instead"
        ) from None


def _check_files(path: Path, required: tuple[str, ...], what: str) -> None:
    missing = [name for name in required if not (path / name).is_file()]
    if missing:
        raise FileNotFoundError(
            f"{what} directory {str(path)!r} lacks {', '.join(missing)}; a saved {what} holds {', '.join(required)}"
        )


HEAD_SUBDIR = "steering_head"


def find_steering_head(run_dir: str | Path) -> Path:
    """The saved steering head of a run: ``run_dir`` itself or ``run_dir/steering_head``.

    Args:
        run_dir: A training run directory, or a head directory.

    Raises:
        FileNotFoundError: Neither place holds config.json + model.safetensors.
    """
    run = Path(run_dir)
    for candidate in (run, run / HEAD_SUBDIR):
        if (candidate / "config.json").is_file() and (candidate / "model.safetensors").is_file():
            return candidate
    raise FileNotFoundError(
        f"run {str(run)!r} holds no steering head (config.json + model.safetensors in it or in its "
        f"{HEAD_SUBDIR}/); save one with SteeringHead.save_pretrained"
    )


def stage_steering_head(run_dir: str | Path, staging: str | Path) -> list[Path]:
    """Loads a run's steering head (checking it) and writes exactly the files to upload.

    Args:
        run_dir: Run or head directory (see ``find_steering_head``).
        staging: Empty directory the upload files are written to.

    Returns:
        The staged files, sorted: README.md, config.json, model.safetensors.
    """
    from policies.steering_head import SteeringHead

    head = SteeringHead.from_pretrained(find_steering_head(run_dir))
    head.save_pretrained(staging)
    return sorted(Path(staging).iterdir())


def push_steering_head(run_dir: str | Path, repo_id: str, private: bool = False, api: object | None = None) -> str:
    """Uploads a run's steering head to the Hub as a model repo.

    The token comes from huggingface_hub's usual sources (``HF_TOKEN``, the
    stored login); it is never printed or logged here.

    Args:
        run_dir: Run or head directory.
        repo_id: Target ``owner/name``.
        private: Create the repo private.
        api: A ``huggingface_hub.HfApi`` (default: a new one).

    Returns:
        The repo's URL.

    Raises:
        ValueError: Bad repo id, or the Hub refused (no token, no rights, no network).
    """
    import tempfile

    from huggingface_hub import HfApi

    if not REPO_ID.match(repo_id):
        raise ValueError(f"--repo-id {repo_id!r} is not of the form owner/name (letters, digits, '-', '_', '.')")
    api = api or HfApi()
    with tempfile.TemporaryDirectory(prefix="tacex-push-") as staging:
        stage_steering_head(run_dir, staging)
        try:
            url = api.create_repo(repo_id, repo_type="model", private=private, exist_ok=True)
            api.upload_folder(folder_path=staging, repo_id=repo_id, repo_type="model",
                              commit_message="Upload TacEx steering head")
        except Exception as err:  # huggingface_hub raises many types; none carries the token
            status = getattr(getattr(err, "response", None), "status_code", None)
            reason = type(err).__name__ + (f", HTTP {status}" if status else "")
            raise ValueError(
                f"could not upload to {repo_id!r} ({reason}); check network access and that HF_TOKEN "
                "(or `hf auth login`) grants write access to that namespace"
            ) from None
    return str(url)
