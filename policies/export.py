"""Exploration and DSRL data as a LeRobotDataset, written through LeRobot's own API.

`export_exploration` turns an exploration buffer (``buffer.safetensors``
written by `tacex_dsrl.explore_experiment`, or any buffer built by
`tacex_dsrl.exploration.make_buffer`) into a LeRobotDataset with
``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` / ``finalize``.
One frame per stored transition, in collection order; the frame holds the
observation *before* the step and the step's action and outcomes
(LeRobot's ``next.*`` convention):

=============================  ==============  =====================================================
feature                        dtype, shape    from the buffer
=============================  ==============  =====================================================
``observation.images.front``   image (64,64,3) ``obs/image`` (only if the run stored images)
``observation.state``          float32 (8,)    ``obs/state``: pad centre (3), fingers (2), carrier velocity (3)
``observation.tactile``        float32 (R,C,3) ``obs/tactile``: force maps in newtons (normal, shear, shear)
``action``                     float32 (4,)    ``actions``: ``[dx, dy, dz, grip]``
``next.reward``                float32 (1,)    ``rewards``: what the learner stored (0 reward-free, task for DrQ)
``next.task_reward``           float32 (1,)    extra ``task_reward``: the env's pick-and-place reward
``next.reward_relabelled``     float32 (1,)    ``relabel(next_object_pos)``, only when a relabel function is given
``next.done``                  bool (1,)       ``dones``: terminal (the scenes never terminate)
``next.pad_contact``           bool (N,)       extras, per object
``next.touched``, ``next.grasped``  bool (N,)  extras, per object
``next.object_pos``            float32 (N, 3)  extra ``next_object_pos`` (privileged, for relabelling)
=============================  ==============  =====================================================

Episodes split where the ``episode_start`` extra is set, so they are the
env's episodes (the last one may be cut short by the run's end). fps is the
scenes' control rate, 20 Hz. Tactile maps were stored as float16 and are
written as float32 (three significant digits, as stored).

DSRL runs, two ways. `export_rollouts` rolls a trained steering head out
through its frozen decoder on its task for K episodes and writes every env
step the robot executed (not only the chunk queries): cameras, state, tactile
maps, the executed ``action``, the chunk's steering action as
``action.noise``, reward, done / truncated / success flags, one LeRobot
episode per env episode, at the control rate (20 fps). A `StepRecorder`
(a ``gymnasium.Wrapper`` directly around the env) captures each executed
action and the observation before it, so the DSRL loop itself records
nothing. That is what ``tacex-dsrl export --run DIR --episodes K`` does
(``app.export`` builds the run's task, decoder and head from its directory).

`export_dsrl` instead writes what a run directory already holds: its newest
verified checkpoint's ``replay.safetensors`` keeps chunk transitions (the
learner's view of the observation at each policy query: image resized to the
learner's size, state, tactile; the steering action ``w``; the chunk's
discounted return and discount), but not the env actions the frozen VLA
executed, nor episode starts, and those actions cannot be recomputed (the VLA
read full-size camera images and the instruction, which the buffer does not
hold). It writes one frame per chunk at ``fps = 20 / query_frequency``:
``observation.*``, ``action.noise`` (w), ``next.reward`` (chunk return, bonus
variants' intrinsic part included), ``next.discount``, ``next.done``; there
is no ``action`` feature. Episode boundaries are recovered exactly: within an
episode one transition's s' is the next transition's s (``next_obs/state ==
obs/state``, bit for bit), and a new episode starts where it is not.

Pushing (`push_dataset`) uploads the dataset folder as a Hub dataset repo the
way ``tacex-dsrl push`` uploads a steering head: the token comes from
huggingface_hub's usual sources (``HF_TOKEN``, the stored login) and is never
printed; ``dry_run`` lists the files instead. The command is ``cli/export.py``, which calls
``app.export.export`` (``tacex-dsrl export --run DIR --out DATASET_DIR [--repo-id USER/NAME --push --dry-run]``).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from policies.pretrained import REPO_ID
from tacex_dsrl.errors import UserError, user_input
from tacex_dsrl.replay import ReplayBuffer

if TYPE_CHECKING:
    from policies.hub import HubApi

EXPLORE_FPS = 20  # tasks.explore.env: 25 physics steps of 2 ms per control step
LIBERO_FPS = 20  # tasks.libero_env: robosuite control_freq=20
FLAGS = ("pad_contact", "touched", "grasped")
STATE_NAMES = ["pad_x", "pad_y", "pad_z", "finger_left", "finger_right", "vel_x", "vel_y", "vel_z"]
ACTION_NAMES = ["dx", "dy", "dz", "grip"]
BUFFER_FILE = "buffer.safetensors"


def find_buffer(source: str | Path) -> Path:
    """The exploration buffer of ``source``: the file itself, ``source/buffer.safetensors`` or ``source/checkpoint/``'s.

    Args:
        source: A ``buffer.safetensors`` file or an exploration run directory.

    Raises:
        UserError: None of those exists.
    """
    path = Path(source)
    for candidate in (path, path / BUFFER_FILE, path / "checkpoint" / BUFFER_FILE):
        if candidate.is_file():
            return candidate
    raise UserError(
        f"{str(path)!r} holds no exploration buffer (a {BUFFER_FILE} file, or a run directory with one "
        "in it or in its checkpoint/); run `tacex-dsrl explore --keep-buffers` for one"
    )


def ordered(buffer: ReplayBuffer) -> np.ndarray:
    """Indices of the buffer's transitions, oldest first (a full ring buffer wraps at ``ptr``)."""
    n = len(buffer)
    return np.arange(n) if n < buffer.capacity else (buffer.ptr + np.arange(n)) % n


def _obs_features(buffer: ReplayBuffer) -> dict[str, dict]:
    spec = buffer.spec
    features: dict[str, dict[str, Any]] = {}
    if spec.image_shape is not None:
        features["observation.images.front"] = {
            "dtype": "image",
            "shape": tuple(spec.image_shape),
            "names": ["height", "width", "channels"],
        }
    if spec.state_dim:
        names = STATE_NAMES if spec.state_dim == len(STATE_NAMES) else None
        features["observation.state"] = {"dtype": "float32", "shape": (spec.state_dim,), "names": names}
    if spec.tactile_shape is not None:
        features["observation.tactile"] = {
            "dtype": "float32",
            "shape": tuple(spec.tactile_shape),
            "names": ["rows", "cols", "channels"],
        }
    return features


def exploration_features(buffer: ReplayBuffer, relabelled: bool = False) -> dict[str, dict]:
    """The LeRobot features of an exploration buffer's dataset (see the module docstring's table).

    Args:
        buffer: A buffer made by `tacex_dsrl.exploration.make_buffer`.
        relabelled: Add ``next.reward_relabelled``.

    Raises:
        UserError: The buffer lacks the exploration extras.
    """
    missing = [k for k in (*FLAGS, "episode_start", "task_reward", "next_object_pos") if k not in buffer.extras]
    if missing:
        raise UserError(
            f"this buffer lacks the exploration extras {missing}; export_exploration reads buffers "
            "written by `tacex-dsrl explore` (tacex_dsrl.exploration.make_buffer)"
        )
    n_objects = buffer.extras["pad_contact"][0]
    scalar = {"dtype": "float32", "shape": (1,), "names": None}
    features = {
        **_obs_features(buffer),
        "action": {
            "dtype": "float32",
            "shape": (buffer.action_dim,),
            "names": ACTION_NAMES if buffer.action_dim == len(ACTION_NAMES) else None,
        },
        "next.reward": scalar,
        "next.task_reward": scalar,
    }
    if relabelled:
        features["next.reward_relabelled"] = scalar
    features["next.done"] = {"dtype": "bool", "shape": (1,), "names": None}
    for flag in FLAGS:
        features[f"next.{flag}"] = {"dtype": "bool", "shape": (n_objects,), "names": None}
    features["next.object_pos"] = {"dtype": "float32", "shape": (n_objects, 3), "names": ["object", "xyz"]}
    return features


def _observation_frame(buffer: ReplayBuffer, i: int) -> dict[str, np.ndarray]:
    f, frame = buffer.fields, {}
    if buffer.spec.image_shape is not None:
        frame["observation.images.front"] = f["obs/image"][i]
    if buffer.spec.state_dim:
        frame["observation.state"] = f["obs/state"][i].astype(np.float32)
    if buffer.spec.tactile_shape is not None:
        frame["observation.tactile"] = f["obs/tactile"][i].astype(np.float32)
    return frame


def exploration_frame(buffer: ReplayBuffer, i: int, relabelled: np.ndarray | None, task: str) -> dict:
    """The LeRobot frame of stored transition ``i``.

    Args:
        buffer: The exploration buffer.
        i: Storage index.
        relabelled: Relabelled rewards by storage index, or None.
        task: The frame's task string.
    """
    f = buffer.fields
    frame = {
        **_observation_frame(buffer, i),
        "action": f["actions"][i].astype(np.float32),
        "next.reward": f["rewards"][i : i + 1].astype(np.float32),
        "next.task_reward": f["extras/task_reward"][i : i + 1].astype(np.float32),
    }
    if relabelled is not None:
        frame["next.reward_relabelled"] = relabelled[i : i + 1].astype(np.float32)
    frame["next.done"] = f["dones"][i : i + 1] > 0.5
    for flag in FLAGS:
        frame[f"next.{flag}"] = f[f"extras/{flag}"][i] > 0.5
    frame["next.object_pos"] = f["extras/next_object_pos"][i].astype(np.float32)
    return {**frame, "task": task}


def _create(out: Path, repo_id: str | None, fps: int, features: dict, use_videos: bool):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    check_out(out)
    if out.exists():
        out.rmdir()  # LeRobot creates the root itself
    repo_id = repo_id or f"local/{out.name}"
    if not REPO_ID.match(repo_id):
        raise UserError(f"--repo-id {repo_id!r} is not of the form owner/name (letters, digits, '-', '_', '.')")
    return LeRobotDataset.create(repo_id, fps, features, root=out, use_videos=use_videos)


def write_episodes(dataset, episodes: Sequence[np.ndarray], frame_of: Callable[[int], dict]) -> None:
    """Adds each episode's frames (storage indices, in order) and saves it; finalizes the dataset.

    Args:
        dataset: A LeRobotDataset from ``LeRobotDataset.create``.
        episodes: Storage indices of each episode.
        frame_of: Storage index -> frame.
    """
    try:
        for idx in episodes:
            for i in idx:
                dataset.add_frame(frame_of(int(i)))
            dataset.save_episode()
    finally:
        dataset.finalize()


def exploration_episodes(buffer: ReplayBuffer) -> list[np.ndarray]:
    """Storage indices of each episode, split where the ``episode_start`` extra is set."""
    order = ordered(buffer)
    starts = buffer.fields["extras/episode_start"][order] > 0.5
    starts[0] = True  # a wrapped ring buffer's oldest transition opens the first (partial) episode
    return [part for part in np.split(order, np.flatnonzero(starts)[1:]) if len(part)]


def export_exploration(
    source: str | Path,
    out: str | Path,
    repo_id: str | None = None,
    fps: int = EXPLORE_FPS,
    relabel: Callable[[np.ndarray], np.ndarray] | None = None,
    task: str = "explore",
    use_videos: bool = False,
):
    """Writes an exploration buffer as a LeRobotDataset (features: the module docstring's table).

    Args:
        source: A ``buffer.safetensors`` or an exploration run directory (see `find_buffer`).
        out: New directory for the dataset (its LeRobot root).
        repo_id: The dataset's ``owner/name`` (default ``local/<out's name>``).
        fps: Frames per second (the scenes' control rate).
        relabel: Maps next object positions (n, N, 3) to rewards (n,), e.g.
            ``tasks.explore.env.pick_place_reward(scene)``; adds ``next.reward_relabelled``.
        task: The task string of every frame.
        use_videos: Store the camera as MP4 video (LeRobot's default) instead of PNG frames (lossless).

    Returns:
        The written LeRobotDataset.

    Raises:
        UserError: No buffer, a buffer without the exploration extras, an empty one, or a used ``out``.
    """
    with user_input():
        buffer = ReplayBuffer.load(find_buffer(source))
    if len(buffer) == 0:
        raise UserError(f"the buffer in {str(source)!r} holds no transitions; there is nothing to export")
    relabelled = None
    if relabel is not None:
        relabelled = np.asarray(relabel(buffer.fields["extras/next_object_pos"][: len(buffer)]), np.float32)
        if relabelled.shape != (len(buffer),):
            raise ValueError(f"relabel returned shape {relabelled.shape}, expected ({len(buffer)},)")
    features = exploration_features(buffer, relabelled is not None)
    dataset = _create(Path(out), repo_id, fps, features, use_videos)
    write_episodes(dataset, exploration_episodes(buffer), lambda i: exploration_frame(buffer, i, relabelled, task))
    return dataset


# -- DSRL ------------------------------------------------------------------------------------------------


def dsrl_episodes(buffer: ReplayBuffer) -> list[np.ndarray]:
    """Storage indices of each episode of a DSRL replay: a new one starts where s' of the last is not s.

    Raises:
        UserError: The buffer stores no state to compare.
    """
    if not buffer.spec.state_dim:
        raise UserError("this DSRL replay stores no state, so its episode boundaries cannot be recovered")
    order = ordered(buffer)
    s, s_next = buffer.fields["obs/state"][order], buffer.fields["next_obs/state"][order]
    starts = np.ones(len(order), bool)
    starts[1:] = ~np.all(s[1:] == s_next[:-1], axis=1) | (buffer.fields["dones"][order][:-1] > 0.5)
    return np.split(order, np.flatnonzero(starts)[1:])


def dsrl_features(buffer: ReplayBuffer) -> dict[str, dict]:
    """The LeRobot features of a DSRL replay's dataset (see the module docstring)."""
    features = _obs_features(buffer)
    features["action.noise"] = {"dtype": "float32", "shape": (buffer.action_dim,), "names": None}
    for name in ("next.reward", "next.discount"):
        features[name] = {"dtype": "float32", "shape": (1,), "names": None}
    features["next.done"] = {"dtype": "bool", "shape": (1,), "names": None}
    return features


def dsrl_frame(buffer: ReplayBuffer, i: int, task: str) -> dict:
    """The LeRobot frame of DSRL chunk transition ``i``."""
    f = buffer.fields
    return {
        **_observation_frame(buffer, i),
        "action.noise": f["actions"][i].astype(np.float32),
        "next.reward": f["rewards"][i : i + 1].astype(np.float32),
        "next.discount": f["discounts"][i : i + 1].astype(np.float32),
        "next.done": f["dones"][i : i + 1] > 0.5,
        "task": task,
    }


def export_dsrl(
    run_dir: str | Path,
    out: str | Path,
    repo_id: str | None = None,
    query_frequency: int | None = None,
    use_videos: bool = False,
):
    """Writes a DSRL run's replay (its newest verified checkpoint) as a chunk-level LeRobotDataset.

    Args:
        run_dir: A ``tacex-dsrl train`` run directory.
        out: New directory for the dataset.
        repo_id: The dataset's ``owner/name`` (default ``local/<out's name>``).
        query_frequency: Env steps per chunk (default: the run's ``config.json``,
            ``learner.train.query_frequency``); fps is 20 / it.
        use_videos: Store images as MP4 video instead of PNG frames.

    Returns:
        The written LeRobotDataset.

    Raises:
        UserError: No verified checkpoint, an empty replay, no known query frequency, or a used ``out``.
    """
    from tacex_dsrl.dsrl import RunDir

    run = RunDir(run_dir)
    ckpt = run.resume_point(warn=False)
    if ckpt is None:
        raise UserError(
            f"{str(run_dir)!r} holds no DSRL checkpoint (checkpoints/latest.json); "
            "export reads the replay of a `tacex-dsrl train` run"
        )
    buffer = ReplayBuffer.load(ckpt / "replay.safetensors")
    if len(buffer) == 0:
        raise UserError(f"the replay in {str(ckpt)!r} holds no transitions; there is nothing to export")
    config = _run_config(run.path)
    query = query_frequency or (config.get("learner") or {}).get("train", {}).get("query_frequency")
    if not isinstance(query, int) or query < 1:
        raise UserError(
            f"{str(run_dir)!r} has no config.json naming learner.train.query_frequency; "
            "pass query_frequency (env steps per chunk) to export it"
        )
    task = str((config.get("request") or {}).get("task") or "dsrl")
    dataset = _create(Path(out), repo_id, max(1, round(LIBERO_FPS / query)), dsrl_features(buffer), use_videos)
    write_episodes(dataset, dsrl_episodes(buffer), lambda i: dsrl_frame(buffer, i, task))
    return dataset


def _run_config(path: Path) -> dict:
    try:
        config = json.loads((path / "config.json").read_text())
    except (OSError, ValueError):
        return {}
    return config if isinstance(config, dict) else {}


# -- DSRL rollouts ---------------------------------------------------------------------------------------


def check_out(out: str | Path) -> Path:
    """``out`` if a dataset can be written there (absent or an empty directory).

    Raises:
        UserError: ``out`` exists and is not an empty directory.
    """
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UserError(f"--out {str(out)!r} exists and is not empty; give a new directory for the dataset")
    return out


def rollout_features(observation_space: Any, action_dim: int, noise_dim: int) -> dict[str, dict]:
    """The LeRobot features of a DSRL rollout dataset (see `export_rollouts`).

    Args:
        observation_space: The env's ``gymnasium.spaces.Dict``: uint8 (H, W, 3) entries are cameras,
            ``state`` and ``tactile`` float maps; other entries are not exported.
        action_dim: Size of the env action.
        noise_dim: Size of the steering action w.
    """
    features: dict[str, dict[str, Any]] = {}
    for key, space in observation_space.spaces.items():
        shape = tuple(space.shape or ())
        if key == "state":
            features["observation.state"] = {"dtype": "float32", "shape": shape, "names": None}
        elif key == "tactile":
            features["observation.tactile"] = {
                "dtype": "float32",
                "shape": shape,
                "names": ["rows", "cols", "channels"],
            }
        elif space.dtype == np.uint8 and len(shape) == 3 and shape[-1] == 3:
            features[f"observation.images.{key}"] = {
                "dtype": "image",
                "shape": shape,
                "names": ["height", "width", "channels"],
            }
    features["action"] = {"dtype": "float32", "shape": (action_dim,), "names": None}
    features["action.noise"] = {"dtype": "float32", "shape": (noise_dim,), "names": None}
    features["action.chunk_step"] = {"dtype": "int64", "shape": (1,), "names": None}
    features["next.reward"] = {"dtype": "float32", "shape": (1,), "names": None}
    for name in ("next.done", "next.truncated", "next.success"):
        features[name] = {"dtype": "bool", "shape": (1,), "names": None}
    return features


class RolloutWriter:
    """Turns executed env steps into LeRobot frames, one episode per env reset.

    The steering action of the running chunk is set by `steer` before the
    chunk's first env step; each recorded step then carries it as
    ``action.noise`` and its position in the chunk as ``action.chunk_step``.

    Args:
        dataset: A LeRobotDataset from ``LeRobotDataset.create`` with `rollout_features`.
        task: Every frame's task string (the instruction).
    """

    def __init__(self, dataset, task: str) -> None:
        self.dataset, self.task = dataset, task
        self.keys = {
            name: name.removeprefix("observation.images.").removeprefix("observation.")
            for name in dataset.features
            if name.startswith("observation.")
        }
        self.noise: np.ndarray | None = None
        self.chunk_step, self.episode_steps = 0, 0
        self.lengths: list[int] = []  # env steps of each saved episode

    def steer(self, w: np.ndarray) -> None:
        """Starts a chunk steered by ``w``."""
        self.noise, self.chunk_step = np.asarray(w, np.float32).reshape(-1), 0

    def begin_episode(self) -> None:
        """Saves the running episode (if it has steps); the next step opens a new one."""
        if self.episode_steps:
            self.dataset.save_episode()
            self.lengths.append(self.episode_steps)
        self.episode_steps = 0

    def record(self, obs: dict, action: np.ndarray, reward: float, terminated: bool, truncated: bool, info: dict):
        """Adds the frame of one executed step: the observation before it, the action the env got, the outcome."""
        if self.noise is None:
            raise RuntimeError("RolloutWriter.record before any steer(): every chunk starts with its steering action")
        frame: dict[str, Any] = {}
        for name, key in self.keys.items():
            value = np.asarray(obs[key])
            frame[name] = value if value.dtype == np.uint8 else value.astype(np.float32)
        frame["action"] = np.asarray(action, np.float32).reshape(-1)
        frame["action.noise"] = self.noise
        frame["action.chunk_step"] = np.array([self.chunk_step], np.int64)
        frame["next.reward"] = np.array([reward], np.float32)
        frame["next.done"] = np.array([terminated])
        frame["next.truncated"] = np.array([truncated])
        frame["next.success"] = np.array([bool(info.get("is_success", False))])
        self.dataset.add_frame({**frame, "task": self.task})
        self.chunk_step += 1
        self.episode_steps += 1

    def finish(self) -> None:
        """Saves the last episode and finalizes the dataset."""
        try:
            self.begin_episode()
        finally:
            self.dataset.finalize()


class StepRecorder(gym.Wrapper):
    """Hands every step the env executes to a `RolloutWriter`: the observation before it, the action, the outcome.

    Wrap it directly around the env whose actions count as executed (inside a
    safety cap, so the cap's overrides are what is recorded); every reset
    starts a new episode.

    Args:
        env: The env.
        writer: Receives ``begin_episode()`` at each reset and ``record(...)`` after each step.
    """

    def __init__(self, env: gym.Env, writer: RolloutWriter) -> None:
        super().__init__(env)
        self.writer = writer
        self._obs: dict | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Resets the env and opens a new episode; returns (obs, info)."""
        obs, info = self.env.reset(seed=seed, options=options)
        self.writer.begin_episode()
        self._obs = obs
        return obs, info

    def step(self, action):
        """Steps the env and records the step; returns (obs, reward, terminated, truncated, info)."""
        if self._obs is None:
            raise RuntimeError("StepRecorder.step needs an observation: call reset() first")
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.writer.record(self._obs, np.asarray(action), float(reward), bool(terminated), bool(truncated), info)
        self._obs = obs
        return obs, reward, terminated, truncated, info


def export_rollouts(
    env: gym.Env,
    decoder: Any,
    head: Any,
    out: str | Path,
    episodes: int,
    query_frequency: int,
    seed: int = 0,
    repo_id: str | None = None,
    wrap: Callable[[gym.Env], gym.Env] | None = None,
    fps: int = LIBERO_FPS,
    use_videos: bool = False,
    deterministic: bool = True,
):
    """Rolls a steering head out through its frozen decoder and writes every executed env step as a LeRobotDataset.

    Each chunk query, the head reads the observation and picks its steering
    action w (the squashed mean with ``deterministic``, else a sample); the
    decoder turns ``head.noise_space.to_noise(w)`` into an action chunk and
    its first ``query_frequency`` actions run (``tacex_dsrl.rollout.ChunkedEnv``,
    cameras rendered every step). A `StepRecorder` directly around ``env``
    records each executed step as one frame (LeRobot's ``next.*`` convention:
    the observation before the step, its action and outcome):

    ===============================  ==============  ===========================================================
    feature                          dtype, shape    what
    ===============================  ==============  ===========================================================
    ``observation.images.<camera>``  image (H,W,3)   each camera of the env (LIBERO: ``image``, ``wrist_image``)
    ``observation.state``            float32 (S,)    the env's ``state``
    ``observation.tactile``          float32 (R,C,3) force maps in newtons as the policy saw them (after any noise)
    ``action``                       float32 (A,)    the env action executed (after ``wrap``'s cap, if any)
    ``action.noise``                 float32 (D,)    the steering action w of the step's chunk
    ``action.chunk_step``            int64 (1,)      the step's index in its chunk (0: the query step)
    ``next.reward``                  float32 (1,)    the env's reward
    ``next.done``                    bool (1,)       terminated (LIBERO: success)
    ``next.truncated``               bool (1,)       truncated (the episode's step limit)
    ``next.success``                 bool (1,)       the env's ``is_success``
    ===============================  ==============  ===========================================================

    Episode i resets with ``seed + i`` and is one LeRobot episode; fps is the
    env's control rate.

    Args:
        env: The task env (dict observations; LIBERO's ``request_images`` renders on request).
        decoder: Frozen VLA: ``decode(observation, noise) -> (1, chunk_len, action_dim)``, ``instruction``.
        head: A ``policies.steering_head.SteeringHead`` whose noise fits the decoder.
        out: New directory for the dataset (its LeRobot root).
        episodes: Episodes to roll out.
        query_frequency: Env steps executed per chunk.
        seed: First reset seed.
        repo_id: The dataset's ``owner/name`` (default ``local/<out's name>``).
        wrap: Wraps the recorded env before the rollout steps it (e.g. ``tasks.safety.wrap_force_cap``).
        fps: The env's control rate.
        use_videos: Store images as MP4 video instead of PNG frames.
        deterministic: The head's squashed mean (as evaluation) instead of a sampled w.

    Returns:
        (the written LeRobotDataset, the episodes' ``tacex_dsrl.rollout.EpisodeStats``).

    Raises:
        UserError: A non-positive episode count or query frequency, a query frequency beyond the
            decoder's chunk, or a used ``out``.
    """
    import torch

    from tacex_dsrl.rollout import ChunkedEnv, evaluate, steering_noise

    if not isinstance(episodes, int) or episodes < 1:
        raise UserError(f"--episodes must be an integer >= 1, got {episodes!r}")
    chunk = getattr(decoder, "chunk_size", None)
    if not isinstance(query_frequency, int) or query_frequency < 1 or (chunk is not None and query_frequency > chunk):
        raise UserError(
            f"query_frequency {query_frequency!r} must be an integer from 1 to the decoder's chunk of {chunk} actions"
        )
    check_out(out)
    task = getattr(env.unwrapped, "task_description", "") or getattr(decoder, "instruction", "") or "dsrl"
    decoder.instruction = task
    space: Any = env.action_space
    features = rollout_features(env.observation_space, int(np.prod(space.shape)), head.noise_space.dim)
    dataset = _create(Path(out), repo_id, fps, features, use_videos)
    writer = RolloutWriter(dataset, task)
    recorded: gym.Env = StepRecorder(env, writer)
    stepper = ChunkedEnv(
        wrap(recorded) if wrap is not None else recorded,
        decoder,
        query_frequency,
        to_noise=steering_noise(head.noise_space),
        recorder=lambda env, obs: None,  # a recorder makes every step render its cameras
    )

    def act(obs) -> np.ndarray:
        with torch.no_grad():
            w, _ = head(head.observation(obs), deterministic)
        w = w[0].cpu().numpy()
        writer.steer(w)
        return w

    try:
        stats = evaluate(stepper, act, episodes, seed)
    finally:
        writer.finish()
    return dataset, stats


# -- Hub ----------------------------------------------------------------------------------------------


def dataset_files(root: str | Path) -> list[Path]:
    """The files a push uploads: everything under the dataset root but LeRobot's temporary ``images/``."""
    root = Path(root)
    return sorted(p for p in root.rglob("*") if p.is_file() and p.relative_to(root).parts[0] != "images")


def push_dataset(root: str | Path, repo_id: str, private: bool = False, api: HubApi | None = None) -> str:
    """Uploads a written dataset folder to the Hub as a dataset repo, tagged with LeRobot's codebase version.

    The token comes from huggingface_hub's usual sources (``HF_TOKEN``, the
    stored login); it is never printed or logged here.

    Args:
        root: The dataset root (``out`` of an export).
        repo_id: Target ``owner/name``.
        private: Create the repo private.
        api: A ``huggingface_hub.HfApi`` (default: a new one).

    Returns:
        The repo's URL.

    Raises:
        UserError: Bad repo id, not a dataset root, or the Hub refused (no token, no rights, no network).
    """
    from huggingface_hub import HfApi
    from lerobot.datasets.dataset_metadata import CODEBASE_VERSION

    if not REPO_ID.match(repo_id):
        raise UserError(f"--repo-id {repo_id!r} is not of the form owner/name (letters, digits, '-', '_', '.')")
    if not (Path(root) / "meta" / "info.json").is_file():
        raise UserError(f"{str(root)!r} is not a LeRobotDataset root (no meta/info.json); export one first")
    api = api or HfApi()
    try:
        url = api.create_repo(repo_id, repo_type="dataset", private=private, exist_ok=True)
        api.upload_folder(
            folder_path=str(root),
            repo_id=repo_id,
            repo_type="dataset",
            ignore_patterns=["images/"],
            commit_message="Upload TacEx exploration dataset",
        )
        api.create_tag(repo_id, tag=CODEBASE_VERSION, repo_type="dataset", exist_ok=True)
    except Exception as err:  # huggingface_hub raises many types; none carries the token
        status = getattr(getattr(err, "response", None), "status_code", None)
        reason = type(err).__name__ + (f", HTTP {status}" if status else "")
        raise UserError(
            f"could not upload to {repo_id!r} ({reason}); check network access and that HF_TOKEN "
            "(or `hf auth login`) grants write access to that namespace"
        ) from None
    return str(url)
