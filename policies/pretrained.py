"""Finding pretrained files: a local directory, or a Hugging Face Hub repo id.

Everything is loaded from a local directory; a repo id is first fetched with
``huggingface_hub.snapshot_download`` (safe file types only), so a Hub
checkpoint and a local one go through the same code afterwards. With
``HF_HUB_OFFLINE=1``, or when one short probe finds the Hub unreachable, only
the local Hugging Face cache is consulted, so an offline machine gets the
one-sentence error at once instead of after the download's retries.

``policies.vla`` (the frozen VLA) and ``policies.steering_head`` both load
through here. It imports no other module of the project, so neither loader
depends on ``policies.hub`` (the upload side, which loads a steering head to
check it) and no import cycle can form between them.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

REPO_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*/[A-Za-z0-9][A-Za-z0-9_.-]*$")
# Only JSON configs, safetensors weights and text cards are fetched: nothing to unpickle.
SAFE_PATTERNS = ("*.json", "*.safetensors", "*.md", "*.txt", "*.model")
# One HEAD request before downloading: snapshot_download alone retries for about 30 s on a dead network.
PROBE_TIMEOUT_S = 3.0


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

    if _offline():
        online, reason = False, "HF_HUB_OFFLINE is set and it is not in the local cache"
    else:
        online = _hub_reachable()
        reason = "" if online else "no network access: the Hub could not be reached, and it is not in the local cache"
    try:  # offline, a snapshot already in the local cache still loads
        return snapshot_download(repo_id, allow_patterns=list(SAFE_PATTERNS), local_files_only=not online)
    except (OSError, HfHubHTTPError, ValueError) as err:
        reason = reason or f"{type(err).__name__}: no network access, or no such repo"
        raise HubUnavailableError(
            f"{what} {repo_id!r} is not a local directory and could not be downloaded from the Hugging Face Hub "
            f"({reason}); pass the path of a local directory holding it instead"
        ) from None


def _offline() -> bool:
    from huggingface_hub import constants

    # constants reads the variable once, at import; a later export still counts
    return constants.HF_HUB_OFFLINE or os.environ.get("HF_HUB_OFFLINE", "").upper() in {"1", "ON", "YES", "TRUE"}


def _hub_reachable() -> bool:
    import httpx
    from huggingface_hub import constants, get_session

    try:  # any HTTP answer will do: this only tells a dead network from a live one
        get_session().head(constants.ENDPOINT, timeout=PROBE_TIMEOUT_S)
    except (httpx.TransportError, OSError):
        return False
    return True


def _check_files(path: Path, required: tuple[str, ...], what: str) -> None:
    missing = [name for name in required if not (path / name).is_file()]
    if missing:
        raise FileNotFoundError(
            f"{what} directory {str(path)!r} lacks {', '.join(missing)}; a saved {what} holds {', '.join(required)}"
        )
