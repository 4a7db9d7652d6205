"""Success rate of a frozen LeRobot policy on a tactile LIBERO task (a VLA with Gaussian or steered noise, or any).

Each policy query decodes one action chunk and executes its first
``query_frequency`` actions (paper: 20); cameras render only for the
observation of the next query (``env.request_images()``), which is all the
VLA and the steering head read. Without a steering head the noise is the base
policy's own i.i.d. standard Gaussian, drawn from a generator of each episode's
own (``rollout.episode_generator(seed, i)``); with one it is the head's
deterministic (squashed-mean) noise. So an episode's result depends on its
index and nothing else, and N episodes at a time in an ``EnvPool``
(``--num-envs N``, one batched decode per query) give the results one env gives.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from policies.runner import PolicyRunner
from policies.steering_head import SteeringHead
from policies.vla import VLADecoder
from tacex_dsrl import rollout
from tacex_dsrl.errors import UserError
from tacex_dsrl.rollout import ChunkedEnv, ChunkedEnvPool, ImagesOnDemandEnv, episode_generator, stack_observations
from tacex_dsrl.summary import success_stderr


@dataclass(frozen=True)
class EvalConfig:
    """How to evaluate.

    Args:
        episodes: Number of episodes.
        seed: Episode i resets with seed + i (it picks LIBERO's init state); also seeds the noise.
        query_frequency: Actions executed per decoded chunk (paper: 20).
        video_episode: Index of the episode to record (every step rendered), or None.
        video_size: Side in pixels of the recorded frames (None: the policy's input images as they are).
    """

    episodes: int = 10
    seed: int = 0
    query_frequency: int = 20
    video_episode: int | None = None
    video_size: int | None = None

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise UserError(f"episodes must be >= 1; got {self.episodes}")
        if self.query_frequency < 1:
            raise UserError(f"query_frequency must be >= 1; got {self.query_frequency}")
        if self.video_size is not None and not 16 <= self.video_size <= 2048:
            raise UserError(f"video size must be between 16 and 2048 pixels; got {self.video_size}")


@dataclass
class EpisodeResult:
    """One evaluation episode.

    Args:
        success: LIBERO's success check at the end.
        steps: Env steps taken.
        episode_return: Sum of rewards.
        init_state_id: LIBERO init state the episode started from.
    """

    success: bool
    steps: int
    episode_return: float
    init_state_id: int | None = None


@dataclass
class EvalSummary:
    """Success rate with its binomial standard error, and the episodes behind it."""

    policy: str
    task: str
    steering_head: str | None
    episodes: int
    successes: int
    success_rate: float
    success_stderr: float
    seed: int
    query_frequency: int
    seconds: float
    results: list[EpisodeResult] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return asdict(self)

    def write_json(self, path: str | Path) -> Path:
        """Writes the summary as JSON (parents created).

        Args:
            path: Output file.
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        return path


def evaluate(
    decoder: VLADecoder | PolicyRunner,
    env: Any,
    cfg: EvalConfig = EvalConfig(),
    head: SteeringHead | None = None,
    frames: list[np.ndarray] | None = None,
    task: str = "",
) -> EvalSummary:
    """Runs ``cfg.episodes`` episodes and returns the success rate.

    A steerable policy (``VLADecoder``) decodes a chunk per query from Gaussian
    or steered noise and runs ``cfg.query_frequency`` of its actions
    (``rollout.ChunkedEnv``); any other LeRobot policy (``PolicyRunner``) acts
    every step through its own ``select_action`` and action queue, with cameras
    rendered only for the observations its model reads
    (``rollout.ImagesOnDemandEnv``).

    Args:
        decoder: The frozen policy; its instruction is set from the env's.
        env: A tactile LIBERO env (``tasks.make_env``), images rendered on request; or an ``EnvPool`` of
            ``rollout.ChunkRunner`` envs (a steerable policy only; ``num_envs`` episodes at a time, no video).
        cfg: Episodes, seed, query frequency, which episode to record and at what size.
        head: Steering head choosing the noise; None for Gaussian noise.
        frames: If given, the recorded episode's upright agent-view frames are appended.
        task: Task name for the summary.

    Raises:
        UserError: A steering head with a policy that cannot be steered, a chunk
            shorter than ``query_frequency``, a head whose noise space does not fit the decoder, or a
            pool with a policy that cannot batch its queries or with ``frames``.
    """
    check_head(decoder, head)
    pooled = hasattr(env, "call_async")
    if pooled:
        check_num_envs(decoder, env.n, frames is not None)
    # isinstance, not ``decoder.steerable``, so the checker knows which class each branch has (the same test:
    # steerable is True on VLADecoder and False on PolicyRunner, class constants)
    if isinstance(decoder, VLADecoder) and decoder.chunk_size < cfg.query_frequency:
        raise UserError(
            f"query_frequency {cfg.query_frequency} exceeds the policy's action chunk of {decoder.chunk_size}; "
            f"pass a query frequency of at most {decoder.chunk_size}"
        )
    if pooled and isinstance(decoder, VLADecoder):
        return _summary(decoder, head, cfg, task, *_evaluate_pool(decoder, env, cfg, head))
    decoder.instruction = getattr(env.unwrapped, "task_description", decoder.instruction)
    act: Callable[[Any], Any]
    stepper: ChunkedEnv | ImagesOnDemandEnv
    generator: list[torch.Generator] = []  # the running episode's
    if isinstance(decoder, VLADecoder):
        if head is None:
            act = lambda obs: decoder.sample_noise(1, generator[0])  # noqa: E731
        else:
            act = lambda obs: head.noise(head.observation(obs))  # noqa: E731
        stepper = ChunkedEnv(env, decoder, cfg.query_frequency)
    else:
        act, stepper = decoder.act, ImagesOnDemandEnv(env, decoder.needs_fresh_images, on_reset=decoder.reset)

    def before_episode(i: int) -> None:
        generator[:] = [episode_generator(cfg.seed, i)]
        recording = frames is not None and cfg.video_episode == i
        stepper.recorder = frame_recorder(frames, cfg.video_size) if recording and frames is not None else None

    start = time.perf_counter()
    stats = rollout.evaluate(stepper, act, cfg.episodes, cfg.seed, before_episode)
    return _summary(decoder, head, cfg, task, stats, time.perf_counter() - start)


def _evaluate_pool(
    decoder: VLADecoder, pool: Any, cfg: EvalConfig, head: SteeringHead | None
) -> tuple[list[rollout.EpisodeStats], float]:
    """The episodes of ``evaluate`` on a pool, N at a time, one batched decode (and head call) per query."""
    venv = ChunkedEnvPool(pool, decoder, cfg.query_frequency)
    decoder.instruction = venv.get_attr("task_description") or decoder.instruction
    generators = [episode_generator(cfg.seed, i) for i in range(cfg.episodes)]

    def act(observations: list, episodes: list[int]) -> torch.Tensor:
        if head is None:
            return torch.cat([decoder.sample_noise(1, generators[i]) for i in episodes])
        return head.noise(head.observation(stack_observations(observations)))

    start = time.perf_counter()
    stats = rollout.evaluate_pool(venv, act, cfg.episodes, cfg.seed)
    return stats, time.perf_counter() - start


def _summary(
    decoder: VLADecoder | PolicyRunner,
    head: SteeringHead | None,
    cfg: EvalConfig,
    task: str,
    stats: list[rollout.EpisodeStats],
    seconds: float,
) -> EvalSummary:
    results = [EpisodeResult(s.success, s.steps, s.episode_return, s.reset_info.get("init_state_id")) for s in stats]
    successes = sum(r.success for r in results)
    return EvalSummary(
        policy=decoder.name,
        task=task,
        steering_head=None if head is None else head.source,
        episodes=cfg.episodes,
        successes=successes,
        success_rate=successes / cfg.episodes,
        success_stderr=success_stderr(successes, cfg.episodes),
        seed=cfg.seed,
        query_frequency=cfg.query_frequency if decoder.steerable else decoder.n_action_steps,
        seconds=seconds,
        results=results,
    )


def check_num_envs(policy: VLADecoder | PolicyRunner, num_envs: int, video: bool = False) -> None:
    """Refuses ``num_envs`` > 1 where the envs' queries cannot be one batch: a ``select_action`` policy, or a video.

    Args:
        policy: The loaded policy.
        num_envs: Envs asked for.
        video: Whether an episode is to be recorded.

    Raises:
        UserError: One sentence naming what was wrong and what is accepted.
    """
    if num_envs < 1:
        raise UserError(f"--num-envs must be >= 1, got {num_envs}")
    if num_envs == 1:
        return
    if not isinstance(policy, VLADecoder):
        raise UserError(
            f"--num-envs {num_envs} decodes the envs' queries in one batch, which needs a policy that starts from "
            f"noise (pi0, pi05, smolvla, DDIM diffusion); policy {policy.name!r} ({policy.policy_type}) acts through "
            "its own select_action one env at a time, so pass --num-envs 1"
        )
    if video:
        raise UserError(
            f"--video records one episode in this process; drop --video or pass --num-envs 1, not {num_envs}"
        )


def check_head(policy: VLADecoder | PolicyRunner, head: SteeringHead | None) -> None:
    """Refuses a steering head the policy cannot use: a policy that does not start from noise, or another noise shape.

    Raises:
        UserError: One sentence naming the policy and what is accepted.
    """
    if head is None:
        return
    if not isinstance(policy, VLADecoder):  # the steerable class (PolicyRunner.steerable is False)
        raise UserError(
            f"policy {policy.name!r} ({getattr(policy, 'policy_type', 'this type')}) does not start from noise, so a "
            "steering head cannot steer it; drop --steering-head, or use a pi0, pi05, smolvla or DDIM diffusion policy"
        )
    if head.noise_space.noise_shape != policy.noise_shape:
        raise UserError(
            f"the steering head makes noise of shape {head.noise_space.noise_shape}, but the policy starts from "
            f"{policy.noise_shape}; use a head trained for this policy"
        )


def frame_recorder(frames: list[np.ndarray], size: int | None = None) -> Callable[[Any, dict], None]:
    """A ``ChunkedEnv`` recorder appending the upright agent view after the reset and every step.

    Args:
        frames: Receives uint8 (H, W, 3) frames.
        size: Render each frame at this side with the env's ``render_frame`` (None: the observation's image).
    """

    def record(env, obs: dict) -> None:
        if size is not None and hasattr(env.unwrapped, "render_frame"):
            frames.append(np.ascontiguousarray(env.unwrapped.render_frame(size)))
        else:
            frames.append(np.ascontiguousarray(obs["image"][::-1, ::-1]))

    return record


def write_mp4(frames: list[np.ndarray], path: str | Path, fps: int = 20) -> Path:
    """Writes uint8 (H, W, 3) RGB frames as an H.264 (or MPEG-4) MP4 with PyAV.

    Args:
        frames: The frames, all the same size.
        path: Output file.
        fps: Frames per second (LIBERO control: 20 Hz).
    """
    import av

    if not frames:
        raise ValueError("no frames to write; the recorded episode has none")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    with av.open(str(path), mode="w") as container:
        codec: Literal["libx264", "mpeg4"] = "libx264" if "libx264" in av.codecs_available else "mpeg4"
        stream = container.add_stream(codec, rate=fps)
        stream.width, stream.height, stream.pix_fmt = w + w % 2, h + h % 2, "yuv420p"
        for frame in frames:
            padded = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
            container.mux(stream.encode(av.VideoFrame.from_ndarray(padded, format="rgb24")))
        container.mux(stream.encode())
    return path
