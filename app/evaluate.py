"""``tacex-dsrl eval`` as one Python call: success rate of any LeRobot policy on a tactile LIBERO task.

Loads the policy with ``policies.runner.load_policy`` (a steerable
``VLADecoder`` for π0, π0.5, SmolVLA and DDIM Diffusion, a ``PolicyRunner``
for every other type) and a steering head if one is named, builds the task
from ``tasks`` (behind the ``--tactile-noise`` corruption and the
``--max-contact-force`` cap when asked; without a cap a measure-only
``tasks.safety.ForceCap``, so every summary has ``safety``), runs
``policies.evaluation.evaluate`` and writes the JSON summary (and an MP4 of one
episode). `EvalRequest` says
what; `run` checks it all before the first episode and refuses to replace
saved files unless asked. ``task="all"`` (`run_all`) evaluates the paper's
eight tasks with the policy loaded once and writes one table (`success_table`):
success ± s.e. per task and their mean, as Markdown and JSON next to the
per-task summaries.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from policies.evaluation import EvalConfig, EvalSummary, evaluate, write_mp4
from tacex_dsrl.errors import UserError, user_input

VIDEO_SIZE = 256  # side of the recorded MP4's frames: large enough to watch (the policy's images are 64-224 px)
ALL_TASKS = "all"  # --task all: the paper's eight tactile LIBERO-90 tasks (tasks.TASK_NAMES)
DEFAULT_IMAGE_SIZE = 128  # render size for a policy that declares no camera


@dataclass(frozen=True)
class EvalRequest:
    """One evaluation as the CLI describes it.

    Args:
        policy: LeRobot checkpoint: Hub repo id or local directory.
        task: Tactile LIBERO task, ``"libero_90/58"`` or ``"58"``, or ``"all"`` (the eight, `run_all`).
        cfg: Episodes, seed, query frequency, video frame size.
        steering_head: Steering head directory or repo id; None for Gaussian noise.
        max_episode_steps: Truncation (None: the task's 400).
        image_size: Camera size (None: the policy's declared image size).
        device: Torch device (``"auto"``: CUDA when available, else CPU).
        tokenizer: Local tokenizer directory replacing the checkpoint's.
        output: JSON summary path (None: ``runs/eval/libero_90-<id>-seed<S>.json``); for ``task="all"``
            the table's JSON (None: ``runs/eval/libero_90-all-seed<S>.json``), the per-task summaries beside it.
        video: MP4 path of the first episode, or None.
        overwrite: Replace an existing summary or video.
        camera_map: ``--camera-map`` text, ``FEATURE=CAMERA,...`` (``policies.cameras.parse_camera_map``).
        tactile_noise: ``--tactile-noise`` spec (``tasks.tactile_noise.parse_noise_spec``); None: a clean sensor.
        max_contact_force: ``--max-contact-force`` cap in newtons (``tasks.safety.ForceCap``); None: no cap.
        num_envs: Episodes run at a time, each env in its own worker process (``tacex_dsrl.vector.EnvPool``),
            their queries decoded in one batch; the results are those of one env. A steerable policy only, no video.

    Raises:
        UserError: A non-positive episode length, image size or env count, a bad camera map, noise spec or
            force cap, or a video with ``task="all"`` or with more than one env.
    """

    policy: str
    task: str
    cfg: EvalConfig = field(default_factory=EvalConfig)
    steering_head: str | None = None
    max_episode_steps: int | None = None
    image_size: int | None = None
    device: str = "auto"
    tokenizer: str | None = None
    output: Path | None = None
    video: Path | None = None
    overwrite: bool = False
    camera_map: str | None = None
    tactile_noise: str | None = None
    max_contact_force: float | None = None
    num_envs: int = 1

    def __post_init__(self) -> None:
        from policies.cameras import parse_camera_map

        if not isinstance(self.num_envs, int) or self.num_envs < 1:
            raise UserError(f"--num-envs must be an integer >= 1 (episodes run at a time), got {self.num_envs!r}")
        if self.num_envs > 1 and self.video is not None:
            raise UserError(
                f"--video records one episode in this process; drop --video or pass --num-envs 1, not {self.num_envs}"
            )

        for name in ("max_episode_steps", "image_size"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise UserError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
        if self.camera_map is not None:
            parse_camera_map(self.camera_map)
        check_robustness(self.tactile_noise, self.max_contact_force)
        if self.video is not None and is_all(self.task):
            raise UserError("--video records one episode of one task; pass a single --task (e.g. 58) with --video")


def is_all(task: str | int) -> bool:
    """True if ``task`` asks for the eight tasks (``"all"``)."""
    return str(task).strip().lower() == ALL_TASKS


def check_robustness(tactile_noise: str | None, max_contact_force: float | None) -> tuple[str | None, float | None]:
    """The canonical ``--tactile-noise`` spec (None when it turns nothing on) and the checked force cap.

    Args:
        tactile_noise: A spec string or None.
        max_contact_force: A cap in newtons or None.

    Raises:
        UserError: One sentence: a malformed spec, or a cap that is not a force > 0.
    """
    from tasks.safety import check_max_force
    from tasks.tactile_noise import parse_noise_spec

    cfg = parse_noise_spec(tactile_noise)
    return (cfg.to_spec() if cfg.active else None), check_max_force(max_contact_force)


def robust_env(env, tactile_noise: str | None, max_contact_force: float | None, seed: int, measure: bool = False):
    """``env`` behind the tactile corruption and, outside it, the force cap (which reads the sensor the policy sees).

    Args:
        env: A tactile env from ``tasks.make_env``.
        tactile_noise: ``--tactile-noise`` spec or None.
        max_contact_force: ``--max-contact-force`` or None.
        seed: Seed of the noise stream when the first reset gets none.
        measure: Without a cap, put a measure-only ``ForceCap`` (``tasks.safety.REFERENCE_FORCE``,
            ``enforce=False``: actions unchanged) in the cap's place, so the run records its
            safety figures all the same.

    Returns:
        (the wrapped env, the ``tasks.safety.ForceCap``, or None without a cap and ``measure``).

    Raises:
        UserError: A bad spec or cap, or a cap the env refuses (e.g. at or below one LIBERO gripper step).
    """
    from tasks.safety import ForceCap, wrap_force_cap
    from tasks.tactile_noise import wrap_tactile_noise

    env = wrap_force_cap(wrap_tactile_noise(env, tactile_noise, seed=seed), max_contact_force, measure=measure)
    return env, (env if isinstance(env, ForceCap) else None)


def chunk_env(
    index: int,
    task: str,
    image_size: int,
    max_episode_steps: int | None,
    tactile_noise: str | None,
    max_contact_force: float | None,
    seed: int,
    measure: bool = False,
):
    """Env ``index`` of an ``EnvPool`` for ``--num-envs``: the task env that one-env runs build, as a ``ChunkRunner``.

    Every worker builds the same env (the same ``seed``); its episodes differ by their reset seeds,
    which the caller gives each (evaluation: ``seed + episode``; training: ``dsrl.episode_seed``).

    Args:
        index: The worker's index (the env is the same for all).
        task: ``"libero_90/<id>"``.
        image_size: Camera size.
        max_episode_steps: Truncation (None: the task's).
        tactile_noise: Canonical ``--tactile-noise`` spec or None.
        max_contact_force: ``--max-contact-force`` or None.
        seed: Seed of the env and the noise stream when a reset gets none.
        measure: Without a cap, a measure-only ``ForceCap`` all the same (`robust_env`).
    """
    import tasks
    from tacex_dsrl.rollout import ChunkRunner

    kwargs = {} if max_episode_steps is None else {"max_episode_steps": max_episode_steps}
    env = tasks.make_env(task, tactile=True, image_size=image_size, seed=seed, **kwargs)
    try:
        env, _ = robust_env(env, tactile_noise, max_contact_force, seed, measure)
    except Exception:
        env.close()
        raise
    return ChunkRunner(env)


def open_pool(n: int, **env_args):
    """An ``EnvPool`` of ``n`` workers, worker i holding ``chunk_env(i, **env_args)``.

    Raises:
        UserError: A worker refused its env with one sentence (a bad task, noise spec or cap).
    """
    import functools

    from tacex_dsrl.vector import EnvPool

    return EnvPool(functools.partial(chunk_env, **env_args), n)


def pool_safety(pool) -> dict:
    """The ``ForceCap.stats`` of every worker's env as one (episodes and their peaks in worker order).

    Every worker's env must be behind a ``ForceCap`` (a cap, or ``measure=True`` in `chunk_env`).
    """
    parts = pool.call("stats")
    peaks = [p for part in parts for p in part["peak_force"]]
    steps = sum(part["steps"] for part in parts)
    interventions = sum(part["interventions"] for part in parts)
    return {
        **{k: parts[0][k] for k in ("max_force", "max_taxel_force", "enforced")},
        "episodes": sum(part["episodes"] for part in parts),
        "steps": steps,
        "interventions": interventions,
        "violations": sum(part["violations"] for part in parts),
        "intervention_rate": interventions / steps if steps else 0.0,
        "peak_force": peaks,
        "peak_force_max": max(peaks, default=0.0),
        "peak_force_mean": float(np.mean(peaks)) if peaks else 0.0,
    }


def output_path(req: EvalRequest) -> Path:
    """Where the summary goes: ``req.output``, else ``runs/eval/libero_90-<id>-seed<S>.json``.

    Raises:
        UserError: An unknown task.
    """
    import tasks

    if req.output is not None:
        return Path(req.output)
    if is_all(req.task):
        return Path("runs") / "eval" / f"libero_90-{ALL_TASKS}-seed{req.cfg.seed}.json"
    with user_input():
        task_id = tasks.parse_task_name(req.task)
    return Path("runs") / "eval" / f"libero_90-{task_id}-seed{req.cfg.seed}.json"


def all_paths(req: EvalRequest) -> tuple[Path, Path, dict[int, Path]]:
    """Where ``task="all"`` writes: (table JSON, table Markdown, task id -> per-task summary beside them)."""
    import tasks

    table = output_path(req)
    ids = [tasks.parse_task_name(name) for name in tasks.TASK_NAMES]
    return table, table.with_suffix(".md"), {i: table.parent / f"libero_90-{i}-seed{req.cfg.seed}.json" for i in ids}


def _refuse_existing(paths) -> None:
    for path in paths:
        if path is not None and Path(path).exists():
            raise UserError(f"{str(path)!r} exists; pass --overwrite to replace it, or another path")


def run(req: EvalRequest) -> tuple[EvalSummary, Path]:
    """Evaluates and writes the summary (and the video); returns the summary and its path.

    Args:
        req: What to evaluate, and where to write.

    Raises:
        UserError: A bad task, device, policy or steering head, or a summary or video that
            exists without ``overwrite``.
        FileNotFoundError: The policy or steering head cannot be found or downloaded.
    """
    import tasks

    if is_all(req.task):
        raise UserError("app.evaluate.run evaluates one task; call app.evaluate.run_all for task 'all'")
    with user_input():
        tasks.parse_task_name(req.task)  # a bad task is named before the paths
    output = output_path(req)
    if not req.overwrite:
        _refuse_existing((output, req.video))
    policy, head = load(req)
    summary, extra = evaluate_loaded(policy, head, req.task, req, video=req.video)
    write_summary(summary, extra, output)
    return summary, output


def run_all(req: EvalRequest) -> tuple[dict, Path, Path]:
    """Evaluates the eight tasks with the policy loaded once; writes each summary and the table.

    Args:
        req: What to evaluate (its ``task`` is ignored: all eight run), and where the table goes.

    Returns:
        The table (`success_table`), its JSON path and its Markdown path.

    Raises:
        UserError: As `run`; every path is checked before the policy loads.
    """
    import tasks

    table_json, table_md, per_task = all_paths(req)
    if not req.overwrite:
        _refuse_existing((table_json, table_md, *per_task.values()))
    policy, head = load(req)
    rows = []
    for name, path in zip(tasks.TASK_NAMES, per_task.values()):
        summary, extra = evaluate_loaded(policy, head, name, req)
        rows.append(json.loads(write_summary(summary, extra, path).read_text()))
    table = success_table(rows)
    write_table(table, table_json, table_md)
    return table, table_json, table_md


def write_summary(summary: EvalSummary, extra: dict, path: Path) -> Path:
    """Writes the summary's JSON with ``extra`` (camera map, tactile noise, force cap and its stats) merged in."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**summary.to_dict(), **extra}, indent=2) + "\n")
    return path


def success_table(summaries: list[dict]) -> dict:
    """The ``--task all`` table: success ± standard error per task and their mean.

    The mean's standard error is ``sqrt(sum(se_i^2)) / n``: the tasks' episodes are independent.

    Args:
        summaries: Per-task summaries as written (``EvalSummary.to_dict``): ``task``, ``success_rate``,
            ``success_stderr``, ``successes``, ``episodes``.

    Returns:
        ``{"policy", "steering_head", "rows": [{"task", "success_rate", "success_stderr", "successes",
        "episodes"}], "mean": {"success_rate", "success_stderr"}}``.

    Raises:
        ValueError: No summaries.
    """
    if not summaries:
        raise ValueError("success_table needs at least one task summary")
    keys = ("task", "success_rate", "success_stderr", "successes", "episodes")
    rows = [{k: s[k] for k in keys} for s in summaries]
    n = len(rows)
    mean = {
        "success_rate": sum(r["success_rate"] for r in rows) / n,
        "success_stderr": math.sqrt(sum(r["success_stderr"] ** 2 for r in rows)) / n,
    }
    return {
        "policy": summaries[0].get("policy"),
        "steering_head": summaries[0].get("steering_head"),
        "rows": rows,
        "mean": mean,
    }


def format_table(table: dict) -> str:
    """The table as Markdown: one row per task and the mean, success rates as ``0.400 ± 0.219``."""
    head = table["steering_head"] or "Gaussian noise"
    lines = [
        f"Success rate of {table['policy']} ({head}); ± is the standard error.",
        "",
        "| task | success | episodes |",
        "|---|---|---|",
    ]
    for r in table["rows"]:
        lines.append(
            f"| {r['task']} | {r['success_rate']:.3f} ± {r['success_stderr']:.3f} | {r['successes']}/{r['episodes']} |"
        )
    m = table["mean"]
    lines.append(
        f"| mean | {m['success_rate']:.3f} ± {m['success_stderr']:.3f} | "
        f"{sum(r['successes'] for r in table['rows'])}/{sum(r['episodes'] for r in table['rows'])} |"
    )
    return "\n".join(lines) + "\n"


def write_table(table: dict, json_path: Path, md_path: Path) -> None:
    """Writes the table as JSON and as Markdown (parents created)."""
    Path(json_path).parent.mkdir(parents=True, exist_ok=True)
    Path(json_path).write_text(json.dumps(table, indent=2) + "\n")
    Path(md_path).write_text(format_table(table))


def load(req: EvalRequest):
    """Loads the request's policy and steering head; returns (policy, head or None).

    A steering head with a policy that cannot be steered is refused here, before
    any env is built, with the sentence ``policies.evaluation.evaluate`` uses.

    Raises:
        UserError: A bad device, policy, camera map or steering head, or a steering head with a policy
            that cannot be steered (before any env is built).
        FileNotFoundError: The policy or steering head cannot be found or downloaded.
    """
    from policies.evaluation import check_head, check_num_envs
    from policies.runner import load_policy
    from policies.steering_head import SteeringHead

    with user_input():
        device = resolve_device(req.device)
        head = None if req.steering_head is None else SteeringHead.from_pretrained(req.steering_head, device=device)
        policy = load_policy(req.policy, device=device, tokenizer=req.tokenizer, camera_map=req.camera_map)
    check_head(policy, head)
    check_num_envs(policy, req.num_envs)
    return policy, head


def evaluate_loaded(
    policy, head, task: str | int, req: EvalRequest, video: Path | None = None
) -> tuple[EvalSummary, dict]:
    """Builds ``task``'s env as ``req`` asks (size, length, noise, cap) and evaluates the loaded policy on it.

    Args:
        policy: A ``VLADecoder`` or ``PolicyRunner`` (`load`).
        head: Steering head or None.
        task: Tactile LIBERO task.
        req: Episodes, seed, image size, episode length, tactile noise, force cap.
        video: MP4 path for episode ``cfg.video_episode`` (0 if None).

    Returns:
        The summary and what the JSON records beside it: ``camera_map``, ``tactile_noise``,
        ``max_contact_force`` and ``safety`` (``ForceCap.stats``; without a cap, measured at
        ``tasks.safety.REFERENCE_FORCE`` with ``"enforced": false``).

    Raises:
        UserError: A steering head with a policy that cannot be steered, or any other refusal of
            ``policies.evaluation.evaluate``.
    """
    import tasks

    noise, cap = check_robustness(req.tactile_noise, req.max_contact_force)
    with user_input():
        name = f"libero_90/{tasks.parse_task_name(task)}"
        size = req.image_size or decoder_image_size(policy)
    if req.num_envs > 1:
        return _evaluate_pooled(policy, head, name, req, size, noise, cap)
    with user_input():
        kwargs = {} if req.max_episode_steps is None else {"max_episode_steps": req.max_episode_steps}
        env = tasks.make_env(name, tactile=True, image_size=size, seed=req.cfg.seed, **kwargs)
        try:
            env, force_cap = robust_env(env, noise, cap, req.cfg.seed, measure=True)
        except Exception:
            env.close()
            raise
    cfg = req.cfg
    if video is not None and cfg.video_episode is None:
        cfg = dataclasses.replace(cfg, video_episode=0)
    frames: list[np.ndarray] | None = [] if video is not None else None
    try:
        summary = evaluate(policy, env, cfg, head, frames, task=name)
    finally:
        env.close()
    if video is not None and frames is not None:
        write_mp4(frames, video)
    assert force_cap is not None  # measure=True: a ForceCap with or without a cap
    extra = {
        "camera_map": req.camera_map,
        "tactile_noise": noise,
        "max_contact_force": cap,
        "safety": force_cap.stats(),
    }
    return summary, extra


def _evaluate_pooled(
    policy, head, name: str, req: EvalRequest, size: int, noise: str | None, cap: float | None
) -> tuple[EvalSummary, dict]:
    """``evaluate_loaded`` on ``req.num_envs`` envs in worker processes (the same summary and extras)."""
    from policies.evaluation import check_num_envs

    check_num_envs(policy, req.num_envs)
    with user_input():
        pool = open_pool(
            req.num_envs,
            task=name,
            image_size=size,
            max_episode_steps=req.max_episode_steps,
            tactile_noise=noise,
            max_contact_force=cap,
            seed=req.cfg.seed,
            measure=True,
        )
    try:
        summary = evaluate(policy, pool, req.cfg, head, None, task=name)
        extra: dict[str, Any] = {"camera_map": req.camera_map, "tactile_noise": noise, "max_contact_force": cap}
        extra["safety"] = pool_safety(pool)
    finally:
        pool.close()
    return summary, extra


def evaluate_on_task(
    policy: str | Path,
    task: str | int,
    cfg: EvalConfig = EvalConfig(),
    steering_head: str | Path | None = None,
    max_episode_steps: int | None = None,
    image_size: int | None = None,
    device: str = "auto",
    tokenizer: str | None = None,
    video: str | Path | None = None,
) -> EvalSummary:
    """Loads any LeRobot policy (and optionally a steering head), builds the task, and evaluates.

    Args:
        policy: LeRobot checkpoint: Hub repo id or local directory.
        task: Tactile LIBERO task, ``"libero_90/58"`` or ``58``.
        cfg: Episodes, seed, query frequency, recorded episode and its frame size.
        steering_head: Steering head directory or repo id; None for Gaussian noise.
        max_episode_steps: Truncation (default: the task's 400).
        image_size: Camera size (default: the policy's declared image size).
        device: Torch device of the VLA and head (``"auto"``: CUDA when available, else CPU).
        tokenizer: Local tokenizer directory replacing the checkpoint's.
        video: MP4 path for episode ``cfg.video_episode`` (0 if None).

    Raises:
        UserError: A bad task, device, policy, steering head or episode length.
        FileNotFoundError: The policy or steering head cannot be found or downloaded.
    """
    req = EvalRequest(
        policy=str(policy),
        task=str(task),
        cfg=cfg,
        steering_head=None if steering_head is None else str(steering_head),
        max_episode_steps=max_episode_steps,
        image_size=image_size,
        device=device,
        tokenizer=tokenizer,
    )
    loaded, head = load(req)
    return evaluate_loaded(loaded, head, task, req, video=None if video is None else Path(video))[0]


def decoder_image_size(decoder) -> int:
    """Side of the policy's first declared camera image (render at it to avoid a resize).

    Args:
        decoder: The loaded ``policies.vla.VLADecoder`` or ``policies.runner.PolicyRunner`` (both keep
            the LeRobot policy as ``.policy``, whose config lists its image features, shapes (C, H, W)).
    """
    features = decoder.policy.config.image_features
    if not features:
        return DEFAULT_IMAGE_SIZE
    return int(next(iter(features.values())).shape[-1])


def resolve_device(name: str) -> str:
    """The torch device ``name`` asks for, checked against this machine.

    Args:
        name: ``"auto"`` (CUDA when available, else CPU), ``"cpu"``, ``"cuda"``, ``"cuda:N"`` or ``"mps"``.

    Raises:
        UserError: ``name`` is not a torch device, or this machine does not have it.
    """
    import torch

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        raise UserError(f"--device {name!r} is not a torch device; accepted: auto, cpu, cuda, cuda:N, mps") from None
    available = {"cpu": True, "cuda": torch.cuda.is_available(), "mps": torch.backends.mps.is_available()}
    have = ", ".join(["auto", *(k for k, ok in available.items() if ok)])
    if not available.get(device.type, False):
        raise UserError(
            f"--device {name!r} is not available on this machine (torch sees no {device.type}); accepted here: {have}"
        )
    if device.type == "cuda" and (device.index or 0) >= torch.cuda.device_count():
        raise UserError(
            f"--device {name!r} names GPU {device.index}, but this machine has {torch.cuda.device_count()}; "
            f"accepted: cuda:0 to cuda:{torch.cuda.device_count() - 1}, or auto"
        )
    return str(device)
