"""``tacex-dsrl export`` as one Python call: an exploration or DSRL run as a LeRobotDataset, optionally pushed.

The dataset itself is written by ``policies.export`` through LeRobot's own
``LeRobotDataset`` API (its docstring lists the features). What needs the
environments lives here: an exploration run's ``explore.json`` names its
scene, and that scene's pick-and-place reward (``tasks.explore.env``, via
``app.explore.scene_reward``) relabels the buffer as ``next.reward_relabelled``.
A DSRL run with ``episodes`` (``--episodes K``) is rolled out instead
(`export_dsrl_rollouts`): its ``config.json`` names the task, the frozen
policy (and tokenizer), the episode length, the tactile noise and the force
cap it trained with, and its ``steering_head/`` is the trained head; the task
is built from ``tasks`` as training built it (noise inside, the cap outside
the recorder, so ``action`` is what the robot executed), and
``policies.export.export_rollouts`` writes every executed env step.
`ExportRequest` says what; `export` checks the options before anything is
written, writes the dataset, then pushes it or (``dry_run``) lists what a push
would upload.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from tacex_dsrl.errors import UserError, user_input

EXPLORE_SCENES_WITH_REWARD = ("single", "multi")  # the scenes whose pick-and-place reward relabels a buffer


@dataclass(frozen=True)
class ExportRequest:
    """One export as the CLI describes it.

    Args:
        run: An exploration run directory (or its ``buffer.safetensors``), or a ``tacex-dsrl train`` run directory.
        out: New directory for the LeRobotDataset (its local root).
        repo_id: The dataset's ``USER/NAME`` (default ``local/<out's name>``); needed to push.
        push: Upload the dataset to the Hub (token from ``HF_TOKEN`` or the stored login).
        dry_run: With ``push``: list the files a push would upload, upload nothing.
        videos: Store camera frames as MP4 video instead of PNG.
        episodes: A DSRL run only: roll its steering head out for this many episodes and write every
            executed env step (None: export the replay's chunk transitions).
        seed: First reset seed of the rolled-out episodes (episode i resets with ``seed + i``).
        device: Torch device of the rolled-out VLA and head (``"auto"``: CUDA when available, else CPU).

    Raises:
        UserError: ``push`` without ``repo_id``, ``dry_run`` without ``push``, a malformed ``repo_id``,
            or ``episodes`` / ``seed`` that are not integers >= 1 / >= 0.
    """

    run: Path
    out: Path
    repo_id: str | None = None
    push: bool = False
    dry_run: bool = False
    videos: bool = False
    episodes: int | None = None
    seed: int = 0
    device: str = "auto"

    def __post_init__(self) -> None:
        from policies.pretrained import REPO_ID

        if self.push and not self.repo_id:
            raise UserError("--push needs --repo-id USER/NAME (the Hub dataset to create or update)")
        if self.dry_run and not self.push:
            raise UserError("--dry-run only applies to --push (it lists the files a push would upload)")
        if self.repo_id is not None and not REPO_ID.match(self.repo_id):
            raise UserError(
                f"--repo-id {self.repo_id!r} is not of the form owner/name (letters, digits, '-', '_', '.')"
            )
        if self.episodes is not None and (not isinstance(self.episodes, int) or self.episodes < 1):
            raise UserError(f"--episodes must be an integer >= 1 (episodes to roll out), got {self.episodes!r}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise UserError(f"--seed must be an integer >= 0, got {self.seed!r}")


@dataclass
class ExportResult:
    """What an export wrote (and pushed).

    Args:
        kind: ``"exploration transitions"``, ``"DSRL chunk transitions"`` or ``"DSRL rollout env steps"``.
        frames: Frames written.
        episodes: Episodes written.
        fps: The dataset's frames per second.
        repo_id: The dataset's id.
        root: The dataset's local root.
        relabelled: The exploration buffer was relabelled with its scene's reward.
        files: With ``dry_run``: the files a push would upload.
        url: After a push: the Hub repo's URL.
        episode_steps: Rolled-out DSRL runs: env steps of each episode.
        successes: Rolled-out DSRL runs: successful episodes.
    """

    kind: str
    frames: int
    episodes: int
    fps: int
    repo_id: str
    root: Path
    relabelled: bool = False
    files: list[Path] = field(default_factory=list)
    url: str | None = None
    episode_steps: list[int] = field(default_factory=list)
    successes: int | None = None


def is_dsrl_run(run: Path) -> bool:
    """True for a ``tacex-dsrl train`` run directory (``checkpoints/`` and no exploration buffer)."""
    from policies.export import BUFFER_FILE

    run = Path(run)
    return (run / "checkpoints").is_dir() and not (run / BUFFER_FILE).is_file()


def scene_relabel(run: Path) -> tuple[Callable | None, str]:
    """The relabel function and task string of an exploration run, from the scene its ``explore.json`` names.

    Args:
        run: The run directory (or its buffer file: its directory is read).

    Returns:
        (``tasks.explore.env.pick_place_reward(scene)``, ``"explore/<scene>"``), or ``(None, "explore")``
        when no readable ``explore.json`` names a scene with a reward.
    """
    from app.explore import scene_reward

    run = Path(run)
    directory = run if run.is_dir() else run.parent
    try:
        scene = json.loads((directory / "explore.json").read_text()).get("scene")
    except (OSError, ValueError, AttributeError):
        return None, "explore"
    if scene not in EXPLORE_SCENES_WITH_REWARD:
        return None, "explore"
    return scene_reward(scene), f"explore/{scene}"


def run_config(run: Path) -> dict:
    """A DSRL run's ``config.json`` as ``tacex-dsrl train`` wrote it.

    Raises:
        UserError: It is missing, unreadable, or names no ``request.task`` / ``request.policy``.
    """
    path = Path(run) / "config.json"
    try:
        config = json.loads(path.read_text())
    except (OSError, ValueError):
        config = None
    request = config.get("request") if isinstance(config, dict) else None
    if not isinstance(request, dict) or not request.get("task") or not request.get("policy"):
        raise UserError(
            f"{str(path)!r} is not a readable `tacex-dsrl train` config naming request.task and request.policy; "
            "a rollout export rebuilds the run's task and policy from it"
        )
    return config


def run_query_frequency(config: dict) -> int | None:
    """Env steps per chunk of a DSRL run, or None if its config names no positive integer for it.

    Args:
        config: The run's ``config.json``: ``learner.train.query_frequency`` (SAC variants) or
            ``run.query_frequency`` (dsrl-ppo).
    """
    train = (config.get("learner") or {}).get("train") or {}
    for value in (train.get("query_frequency"), (config.get("run") or {}).get("query_frequency")):
        if isinstance(value, int) and value >= 1:
            return value
    return None


def export_dsrl_rollouts(req: ExportRequest):
    """Rolls the run's trained steering head out through its frozen VLA on its task; writes every executed step.

    Args:
        req: The run (``config.json``, ``steering_head/``), the dataset directory, ``episodes`` and ``seed``.

    Returns:
        (the written LeRobotDataset, the episodes' ``tacex_dsrl.rollout.EpisodeStats``).

    Raises:
        UserError: No readable config, no steering head (an unfinished run, or dppo, which fine-tunes the VLA
            instead), a policy that cannot be steered or a head that does not fit it, or a used ``req.out``.
    """
    import tasks
    from app.evaluate import decoder_image_size, resolve_device
    from policies.evaluation import check_head
    from policies.export import LIBERO_FPS, check_out, export_rollouts
    from policies.runner import load_policy
    from policies.steering_head import SteeringHead
    from tasks.safety import wrap_force_cap
    from tasks.tactile_noise import wrap_tactile_noise

    assert req.episodes is not None  # export() calls this only with episodes
    config, run = run_config(req.run), Path(req.run)
    request = config["request"]
    head_dir = run / "steering_head"
    if not (head_dir / "config.json").is_file():
        raise UserError(
            f"{str(run)!r} has no steering_head/ (written when `tacex-dsrl train` finishes; dppo writes policy/ "
            "instead); a rollout export needs the trained head"
        )
    query = run_query_frequency(config)
    if query is None:
        raise UserError(
            f"{str(run / 'config.json')!r} names no learner.train.query_frequency or run.query_frequency "
            "(env steps per chunk)"
        )
    check_out(req.out)
    with user_input():
        device = resolve_device(req.device)
        head = SteeringHead.from_pretrained(head_dir, device=device)
        policy = load_policy(request["policy"], device=device, tokenizer=request.get("tokenizer"))
        check_head(policy, head)
        steps = request.get("max_episode_steps")
        kwargs = {} if steps is None else {"max_episode_steps": int(steps)}
        base = tasks.make_env(
            request["task"], tactile=True, image_size=decoder_image_size(policy), seed=req.seed, **kwargs
        )
    cap = request.get("max_contact_force")
    try:
        with user_input():
            env = wrap_tactile_noise(base, request.get("tactile_noise"), seed=req.seed)
        return export_rollouts(
            env,
            policy,
            head,
            req.out,
            req.episodes,
            query,
            seed=req.seed,
            repo_id=req.repo_id,
            wrap=lambda recorded: wrap_force_cap(recorded, cap),
            fps=LIBERO_FPS,
            use_videos=req.videos,
        )
    finally:
        base.close()


def export(req: ExportRequest) -> ExportResult:
    """Writes the run as a LeRobotDataset, then pushes it (or, with ``dry_run``, lists its files).

    Args:
        req: The run, the dataset directory and what to do with it.

    Returns:
        What was written and pushed.

    Raises:
        UserError: No buffer or checkpoint in ``req.run``, an empty one, a used ``req.out``, or the Hub
            refusing the push.
    """
    from policies.export import dataset_files, export_dsrl, export_exploration, push_dataset

    relabel, stats = None, None
    dsrl = is_dsrl_run(req.run)
    if req.episodes is not None and not dsrl:
        raise UserError(
            f"--episodes rolls out a DSRL run's steering head, and {str(req.run)!r} is not a `tacex-dsrl train` "
            "run directory; drop --episodes to export an exploration buffer"
        )
    if req.episodes is not None:
        (dataset, stats), kind = export_dsrl_rollouts(req), "DSRL rollout env steps"
    elif dsrl:
        dataset, kind = export_dsrl(req.run, req.out, req.repo_id, use_videos=req.videos), "DSRL chunk transitions"
    else:
        relabel, task = scene_relabel(req.run)
        dataset = export_exploration(req.run, req.out, req.repo_id, relabel=relabel, task=task, use_videos=req.videos)
        kind = "exploration transitions"
    result = ExportResult(
        kind=kind,
        frames=dataset.meta.total_frames,
        episodes=dataset.meta.total_episodes,
        fps=dataset.meta.fps,
        repo_id=dataset.repo_id,
        root=Path(req.out),
        relabelled=relabel is not None,
    )
    if stats is not None:
        result.episode_steps = [s.steps for s in stats]
        result.successes = sum(s.success for s in stats)
    if req.push and req.dry_run:
        result.files = dataset_files(req.out)
    elif req.push:
        assert req.repo_id is not None  # ExportRequest refuses --push without --repo-id
        result.url = push_dataset(req.out, req.repo_id)
    return result
