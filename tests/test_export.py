"""Exploration and DSRL data as LeRobotDatasets: LeRobot loads them, frames equal the buffer, a loader reads them."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch

pytest.importorskip("lerobot")
pytest.importorskip("mujoco")

from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402

import tasks  # noqa: E402
from policies.export import (  # noqa: E402
    EXPLORE_FPS,
    dataset_files,
    export_dsrl,
    export_exploration,
    push_dataset,
)
from tacex_dsrl.config import TrainConfig  # noqa: E402
from tacex_dsrl.errors import UserError  # noqa: E402
from tacex_dsrl.exploration import make_buffer, mixed_behaviour, run_exploration, spec_of  # noqa: E402
from tacex_dsrl.replay import ReplayBuffer  # noqa: E402
from tasks.explore.env import pick_place_reward  # noqa: E402
from tasks.explore.scripted import ScriptedGrasp  # noqa: E402

STEPS, EPISODE = 120, 40  # three episodes: a scripted grasp (pad contact from step ~29), random, scripted


def explore_run(root: Path, images: bool = False, steps: int = STEPS) -> Path:
    """A random-baseline exploration run of explore/single (scripted grasps every other episode) saved as a run dir."""
    env = tasks.make_env("explore/single", images=images, max_episode_steps=EPISODE, start_xy_range=0.0)
    spec = spec_of(env.observation_space, ("image", "tactile", "state") if images else ("tactile", "state"))
    buffer = make_buffer(spec, 4, len(env.object_names), steps)
    behaviour = mixed_behaviour(ScriptedGrasp(env, 0), every=2, action_dim=4, seed=0)
    run_exploration(env, None, buffer, steps, TrainConfig(), seed=0, behaviour=behaviour)
    env.close()
    root.mkdir(parents=True)
    buffer.save(root / "buffer.safetensors")
    (root / "explore.json").write_text(json.dumps({"scene": "single", "variant": "random", "seed": 0}))
    return root


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    run = explore_run(tmp_path_factory.mktemp("explore") / "single" / "random" / "seed0")
    out = tmp_path_factory.mktemp("datasets") / "explore-single"
    export_exploration(run, out, repo_id="someone/explore-single", relabel=pick_place_reward("single"))
    return run, out


def test_the_dataset_loads_from_its_root_and_its_frames_are_the_buffers_transitions(exported):
    run, out = exported
    buffer = ReplayBuffer.load(run / "buffer.safetensors")
    ds = LeRobotDataset("someone/explore-single", root=out)
    assert len(ds) == len(buffer) == STEPS and ds.meta.total_episodes == STEPS // EPISODE and ds.fps == EXPLORE_FPS
    f = buffer.fields
    assert f["extras/pad_contact"].any(), "the data holds pad contact"
    for i in range(STEPS):
        frame = ds[i]
        np.testing.assert_array_equal(frame["observation.state"].numpy(), f["obs/state"][i])
        np.testing.assert_array_equal(frame["observation.tactile"].numpy(), f["obs/tactile"][i].astype(np.float32))
        np.testing.assert_array_equal(frame["action"].numpy(), f["actions"][i])
        assert frame["next.reward"].item() == f["rewards"][i]
        assert frame["next.task_reward"].item() == pytest.approx(f["extras/task_reward"][i])
        assert frame["next.reward_relabelled"].item() == pytest.approx(f["extras/task_reward"][i], abs=1e-6)
        for flag in ("pad_contact", "touched", "grasped"):
            np.testing.assert_array_equal(frame[f"next.{flag}"].numpy(), f[f"extras/{flag}"][i] > 0.5)
        np.testing.assert_array_equal(frame["next.object_pos"].numpy(), f["extras/next_object_pos"][i])
        assert frame["episode_index"].item() == i // EPISODE and frame["frame_index"].item() == i % EPISODE
        assert frame["timestamp"].item() == pytest.approx((i % EPISODE) / EXPLORE_FPS)
        assert frame["task"] == "explore"
    starts = np.flatnonzero(f["extras/episode_start"][:STEPS] > 0.5)
    assert [int(ds.meta.episodes[k]["dataset_from_index"]) for k in range(ds.meta.total_episodes)] == starts.tolist()


def test_a_policy_dataloader_reads_action_chunks_that_stop_at_episode_ends(exported):
    run, out = exported
    buffer = ReplayBuffer.load(run / "buffer.safetensors")
    # as LeRobot's training builds it for a chunking policy: delta timestamps at the dataset's fps
    horizon = [k / EXPLORE_FPS for k in range(5)]
    ds = LeRobotDataset("someone/explore-single", root=out, delta_timestamps={"action": horizon})
    loader = torch.utils.data.DataLoader(
        ds, batch_size=16, shuffle=True, num_workers=0, generator=torch.Generator().manual_seed(0)
    )
    seen = 0
    for batch in loader:
        assert batch["observation.tactile"].shape[1:] == (32, 64, 3) and batch["action"].shape[1:] == (5, 4)
        for j, index in enumerate(batch["index"].tolist()):
            end = (index // EPISODE + 1) * EPISODE
            for k in range(5):
                expected = buffer.fields["actions"][min(index + k, end - 1)]  # LeRobot repeats the last frame
                np.testing.assert_array_equal(batch["action"][j, k].numpy(), expected)
                assert bool(batch["action_is_pad"][j, k]) == (index + k >= end)
        seen += len(batch["index"])
    assert seen == STEPS


class FakeApi:
    """Records what a push would send."""

    def __init__(self, refuse: bool = False) -> None:
        self.calls, self.refuse = [], refuse

    def create_repo(self, repo_id, repo_type, private, exist_ok):
        if self.refuse:
            import huggingface_hub

            raise huggingface_hub.errors.LocalTokenNotFoundError("Token is required")
        self.calls.append(("create_repo", repo_id, repo_type))
        return f"https://huggingface.co/datasets/{repo_id}"

    def upload_folder(self, folder_path, repo_id, repo_type, ignore_patterns, commit_message):
        files = sorted(
            p
            for p in Path(folder_path).rglob("*")
            if p.is_file() and not any(p.relative_to(folder_path).match(pat + "*") for pat in ignore_patterns)
        )
        self.calls.append(("upload_folder", repo_id, repo_type, files))

    def create_tag(self, repo_id, tag, repo_type, exist_ok):
        self.calls.append(("create_tag", repo_id, tag))


def test_push_uploads_the_dataset_folder_as_a_tagged_dataset_repo(exported, monkeypatch):
    _, out = exported
    monkeypatch.setenv("HF_TOKEN", "hf_sentinel_never_shown")
    api = FakeApi()
    assert (
        push_dataset(out, "someone/explore-single", api=api) == "https://huggingface.co/datasets/someone/explore-single"
    )
    (create, upload, tag) = api.calls
    assert create == ("create_repo", "someone/explore-single", "dataset") and upload[2] == "dataset"
    assert upload[3] == dataset_files(out) and tag == ("create_tag", "someone/explore-single", "v3.0")
    with pytest.raises(UserError) as err:
        push_dataset(out, "someone/explore-single", api=FakeApi(refuse=True))
    assert "could not upload" in str(err.value) and "hf_sentinel" not in str(err.value)
    with pytest.raises(UserError, match="not of the form owner/name"):
        push_dataset(out, "no-slash", api=api)


@pytest.mark.render
def test_camera_frames_export_losslessly(tmp_path):
    run = explore_run(tmp_path / "run", images=True, steps=12)
    export_exploration(run, tmp_path / "ds")
    buffer = ReplayBuffer.load(run / "buffer.safetensors")
    ds = LeRobotDataset("local/ds", root=tmp_path / "ds")
    for i in (0, 5, 11):
        image = ds[i]["observation.images.front"]  # LeRobot: float CHW in [0, 1]
        assert image.shape == (3, 64, 64)
        np.testing.assert_array_equal(
            (image.permute(1, 2, 0) * 255).round().byte().numpy(), buffer.fields["obs/image"][i]
        )


# -- DSRL ---------------------------------------------------------------------------------------------


class ChunkEnv:
    """A fast DSRL task: 8-d state drifting with the steps, success at step ``end_at``, truncation at ``max_steps``."""

    def __init__(self, end_at: int = 30, max_steps: int = 40) -> None:
        self.unwrapped, self.task_description = self, "touch the cube"
        self.end_at, self.max_steps = end_at, max_steps

    def _obs(self):
        return {"image": np.full((16, 16, 3), self.steps, np.uint8), "state": self.start + self.steps / 10}

    def reset(self, seed=None, options=None):
        self.start = np.random.default_rng(seed).normal(size=8).astype(np.float32)
        self.steps = 0
        return self._obs(), {}

    def step(self, action):
        self.steps += 1
        terminated = self.steps >= self.end_at
        reward = float(np.tanh(np.asarray(action)[:3] + self.start[:3]).sum())
        return (
            self._obs(),
            reward,
            terminated,
            self.steps >= self.max_steps and not terminated,
            {"is_success": terminated},
        )

    def close(self):
        pass


class Decoder:
    """Noise straight to actions."""

    policy = SimpleNamespace(config=SimpleNamespace(image_features={}))
    instruction = ""

    def decode(self, obs, noise):
        return torch.tanh(noise[..., :7])


def test_a_dsrl_run_exports_its_chunk_transitions_with_recovered_episodes(tmp_path):
    from policies.dsrl import make_variant
    from policies.noise import NoiseSpace
    from tacex_dsrl.config import DynamicsConfig, EncoderConfig, LearnerConfig, SACConfig
    from tacex_dsrl.dsrl import DSRLConfig, RunDir, train_dsrl

    small = LearnerConfig(
        encoder=EncoderConfig(cnn_channels=(4,), visual_latent_dim=4),
        sac=SACConfig(hidden=(8,)),
        dynamics=DynamicsConfig(num_members=2, hidden=(8,)),
        train=TrainConfig(batch_size=8, utd=1, warmup_steps=40, query_frequency=20),
    )
    cfg = DSRLConfig(
        total_env_steps=120,
        eval_every=1000,
        eval_episodes=0,
        checkpoint_every=1000,
        replay_capacity=100,
        image_size=16,
        seed=5,
    )
    train_dsrl(
        ChunkEnv(),
        Decoder(),
        NoiseSpace("tiled", 50, 32),
        make_variant("dsrl-sac"),
        small,
        cfg,
        tmp_path / "run",
        progress=False,
    )
    buffer = ReplayBuffer.load(RunDir(tmp_path / "run").resume_point() / "replay.safetensors")
    with pytest.raises(UserError, match="query_frequency"):
        export_dsrl(tmp_path / "run", tmp_path / "ds")
    config = {
        "request": {"task": "libero_90/58"},
        "learner": {"train": {"query_frequency": 20}},
    }  # as `train` writes it
    (tmp_path / "run" / "config.json").write_text(json.dumps(config))
    export_dsrl(tmp_path / "run", tmp_path / "ds")
    ds = LeRobotDataset("local/ds", root=tmp_path / "ds")
    # 30-step episodes, chunks of 20: each episode is one full chunk and one cut short by success
    assert len(ds) == len(buffer) == 8 and ds.meta.total_episodes == 4 and ds.fps == 1
    assert "action" not in ds.features and tuple(ds.features["action.noise"]["shape"]) == (buffer.action_dim,)
    for i in range(len(ds)):
        frame = ds[i]
        np.testing.assert_array_equal(frame["action.noise"].numpy(), buffer.fields["actions"][i])
        np.testing.assert_array_equal(frame["observation.state"].numpy(), buffer.fields["obs/state"][i])
        assert frame["next.reward"].item() == buffer.fields["rewards"][i]
        assert frame["next.done"].item() == (i % 2 == 1) and frame["episode_index"].item() == i // 2
        assert frame["task"] == "libero_90/58"
    with pytest.raises(UserError, match="holds no DSRL checkpoint"):
        export_dsrl(tmp_path / "nothing", tmp_path / "ds2")


# -- DSRL rollouts: every executed env step ---------------------------------------------------------------


class ActionLog(gym.Wrapper):
    """Logs each action the env below it receives (what the robot executed) and each episode's length."""

    def __init__(self, env) -> None:
        super().__init__(env)
        self.actions: list[np.ndarray] = []
        self.lengths: list[int] = []

    def reset(self, *, seed=None, options=None):
        self.lengths.append(0)
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        self.actions.append(np.array(action, np.float64))
        self.lengths[-1] += 1
        return self.env.step(action)


class StateDecoder:
    """A frozen stand-in VLA for the exploration hand's 4-d action: tanh(noise W + the pad position)."""

    chunk_size, instruction = 5, ""

    def __init__(self) -> None:
        self.weight = torch.randn(4, 4, generator=torch.Generator().manual_seed(0))

    def decode(self, obs, noise):
        state = torch.as_tensor(np.asarray(obs["state"][:4], np.float32))
        return torch.tanh(noise @ self.weight + state)


QUERY, ROLLOUT_EPISODE = 5, 12  # chunks of 5 env steps, 12-step episodes: chunks 5, 5, 2 (cut by truncation)


def _rollout_setup(seed: int = 0):
    from policies.noise import NoiseSpace
    from policies.steering_head import SteeringHead
    from tacex_dsrl.config import EncoderConfig, SACConfig

    env = ActionLog(tasks.make_env("explore/single", max_episode_steps=ROLLOUT_EPISODE, start_xy_range=0.0))
    torch.manual_seed(seed)
    head = SteeringHead(
        spec_of(env.observation_space, ("tactile", "state")),
        NoiseSpace("tiled", StateDecoder.chunk_size, 4),
        EncoderConfig(tactile_hidden=(8,), tactile_latent_dim=4),
        SACConfig(hidden=(8,)),
    )
    return env, StateDecoder(), head


@pytest.fixture(scope="module")
def rollout(tmp_path_factory):
    from policies.export import export_rollouts

    env, decoder, head = _rollout_setup()
    out = tmp_path_factory.mktemp("rollout") / "ds"
    try:
        _, stats = export_rollouts(env, decoder, head, out, episodes=3, query_frequency=QUERY, seed=7)
    finally:
        env.close()
    return out, env, decoder, head, stats


def test_a_rollout_export_holds_every_executed_env_step_with_its_chunks_noise(rollout):
    out, log, decoder, head, stats = rollout
    ds = LeRobotDataset("local/ds", root=out)
    # every env step, not only the chunk queries: 3 episodes of 12 steps
    assert len(ds) == len(log.actions) == sum(s.steps for s in stats) == 3 * ROLLOUT_EPISODE
    assert ds.meta.total_episodes == 3 and ds.fps == 20
    assert [int(ds.meta.episodes[k]["length"]) for k in range(3)] == log.lengths == [s.steps for s in stats]
    assert {"action", "action.noise", "observation.state", "observation.tactile"} <= set(ds.features)
    for i in range(len(ds)):
        frame = ds[i]
        t = i % ROLLOUT_EPISODE
        assert frame["episode_index"].item() == i // ROLLOUT_EPISODE and frame["frame_index"].item() == t
        np.testing.assert_array_equal(frame["action"].numpy(), log.actions[i].astype(np.float32))
        assert frame["action.chunk_step"].item() == t % QUERY
        assert frame["next.truncated"].item() == (t == ROLLOUT_EPISODE - 1) and not frame["next.done"].item()
        if t % QUERY == 0:  # a query: the head's w for this observation, and the chunk the decoder makes from it
            obs = {"state": frame["observation.state"].numpy(), "tactile": frame["observation.tactile"].numpy()}
            with torch.no_grad():
                w, _ = head(head.observation(obs), True)
            np.testing.assert_allclose(frame["action.noise"].numpy(), w[0].numpy(), rtol=0, atol=1e-6)
            chunk = decoder.decode(obs, head.noise_space.to_noise(frame["action.noise"][None])).numpy()[0]
        else:  # within a chunk: the same noise, the chunk's next action
            np.testing.assert_array_equal(frame["action.noise"].numpy(), ds[i - 1]["action.noise"].numpy())
        np.testing.assert_allclose(frame["action"].numpy(), chunk[t % QUERY], rtol=0, atol=1e-5)
    # episode i resets with seed 7 + i: the first observations differ between episodes
    assert not np.array_equal(ds[0]["observation.state"].numpy(), ds[ROLLOUT_EPISODE]["observation.state"].numpy())


def test_a_rollout_dataset_feeds_a_policy_dataloader(rollout):
    out = rollout[0]
    horizon = [k / 20 for k in range(QUERY)]
    ds = LeRobotDataset("local/ds", root=out, delta_timestamps={"action": horizon})
    loader = torch.utils.data.DataLoader(ds, batch_size=8, shuffle=True, generator=torch.Generator().manual_seed(0))
    seen = 0
    for batch in loader:
        assert batch["action"].shape[1:] == (QUERY, 4) and batch["observation.tactile"].shape[1:] == (32, 64, 3)
        ends = (batch["index"] // ROLLOUT_EPISODE + 1) * ROLLOUT_EPISODE
        padded = batch["index"][:, None] + torch.arange(QUERY)[None] >= ends[:, None]
        assert torch.equal(batch["action_is_pad"], padded)
        seen += len(batch["index"])
    assert seen == 3 * ROLLOUT_EPISODE


def test_a_rollout_behind_a_force_cap_records_the_actions_the_cap_let_through(tmp_path):
    from policies.export import export_rollouts
    from tasks.safety import ForceCap

    env, decoder, head = _rollout_setup(seed=1)
    try:
        export_rollouts(env, decoder, head, tmp_path / "ds", 2, QUERY, wrap=lambda recorded: ForceCap(recorded, 5.0))
    finally:
        env.close()
    ds = LeRobotDataset("local/ds", root=tmp_path / "ds")
    actions = np.stack([ds[i]["action"].numpy() for i in range(len(ds))])
    np.testing.assert_array_equal(actions, np.stack([a.astype(np.float32) for a in env.actions]))
    decoded = []
    for i in range(len(ds)):
        frame = ds[i]
        if frame["action.chunk_step"].item() == 0:
            obs = {"state": frame["observation.state"].numpy()}
            chunk = decoder.decode(obs, head.noise_space.to_noise(frame["action.noise"][None])).numpy()[0]
        decoded.append(chunk[frame["action.chunk_step"].item()])
    # the cap limits how far a closing grip may go past the fingers: some executed grips are not the decoded ones
    assert (actions[:, 3] < np.stack(decoded)[:, 3] - 1e-3).any()


def test_a_rollout_export_refuses_bad_input_in_one_sentence(tmp_path):
    from policies.export import export_rollouts

    env, decoder, head = _rollout_setup()
    try:
        with pytest.raises(UserError, match="--episodes must be an integer >= 1"):
            export_rollouts(env, decoder, head, tmp_path / "a", 0, QUERY)
        with pytest.raises(UserError, match="chunk of 5 actions"):
            export_rollouts(env, decoder, head, tmp_path / "a", 1, 6)
        (tmp_path / "used").mkdir()
        (tmp_path / "used" / "x").write_text("")
        with pytest.raises(UserError, match="exists and is not empty"):
            export_rollouts(env, decoder, head, tmp_path / "used", 1, QUERY)
    finally:
        env.close()
    assert not (tmp_path / "a").exists()
