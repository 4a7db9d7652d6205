"""``tacex-dsrl export`` through ``app.export``: an exploration buffer as a LeRobotDataset, dry-run pushed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("lerobot")
pytest.importorskip("mujoco")

import tasks  # noqa: E402
from app.export import ExportRequest, run_query_frequency, scene_relabel  # noqa: E402
from cli.main import main  # noqa: E402
from tacex_dsrl.config import TrainConfig  # noqa: E402
from tacex_dsrl.errors import UserError  # noqa: E402
from tacex_dsrl.exploration import make_buffer, run_exploration, spec_of  # noqa: E402
from tacex_dsrl.replay import ReplayBuffer  # noqa: E402
from tasks.explore.env import pick_place_reward  # noqa: E402

STEPS, EPISODE = 30, 15  # two random-action episodes of explore/single


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A small random-baseline exploration run saved as ``explore`` leaves one (buffer + explore.json)."""
    root = tmp_path_factory.mktemp("explore") / "single" / "random" / "seed0"
    env = tasks.make_env("explore/single", images=False, max_episode_steps=EPISODE, start_xy_range=0.0)
    buffer = make_buffer(spec_of(env.observation_space, ("tactile", "state")), 4, len(env.object_names), STEPS)
    run_exploration(env, None, buffer, STEPS, TrainConfig(), seed=0)
    env.close()
    root.mkdir(parents=True)
    buffer.save(root / "buffer.safetensors")
    (root / "explore.json").write_text(json.dumps({"scene": "single", "variant": "random", "seed": 0}))
    return root


def test_export_writes_the_buffer_relabelled_and_a_dry_run_push_lists_its_files(run_dir, tmp_path, capsys):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = tmp_path / "ds"
    assert main(["export", "--run", str(run_dir), "--out", str(out), "--repo-id", "u/n", "--push", "--dry-run"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[0].startswith(f"wrote {STEPS} exploration transitions in {STEPS // EPISODE} episodes at 20 fps")
    assert "(u/n), rewards relabelled with its scene's pick-and-place task" in printed[0]
    assert printed[1].startswith("would upload to u/n: ") and "meta/info.json (" in printed[1]
    assert "data/chunk-000/file-000.parquet" in printed[1]
    ds = LeRobotDataset("u/n", root=out)
    buffer = ReplayBuffer.load(run_dir / "buffer.safetensors")
    assert len(ds) == len(buffer) == STEPS and ds[0]["task"] == "explore/single"
    assert "next.reward_relabelled" in ds.features  # explore.json names the scene whose reward relabels it
    expected = pick_place_reward("single")(buffer.fields["extras/next_object_pos"][:STEPS])
    assert [ds[i]["next.reward_relabelled"].item() for i in range(STEPS)] == pytest.approx(expected.tolist())


def test_a_buffer_without_its_explore_json_is_exported_unrelabelled(run_dir, tmp_path, capsys):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    (tmp_path / "bare").mkdir()
    (tmp_path / "bare" / "buffer.safetensors").write_bytes((run_dir / "buffer.safetensors").read_bytes())
    assert main(["export", "--run", str(tmp_path / "bare"), "--out", str(tmp_path / "ds")]) == 0
    assert "relabelled" not in capsys.readouterr().out
    ds = LeRobotDataset("local/ds", root=tmp_path / "ds")
    assert "next.reward_relabelled" not in ds.features and ds[0]["task"] == "explore"


def test_an_unknown_scene_exports_without_relabelling(run_dir, tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "explore.json").write_text(json.dumps({"scene": "moon"}))
    assert scene_relabel(tmp_path / "run") == (None, "explore")
    relabel, task = scene_relabel(run_dir / "buffer.safetensors")  # a buffer file: its directory's explore.json
    assert task == "explore/single" and callable(relabel)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--push"], "--push needs --repo-id USER/NAME"),
        (["--dry-run"], "--dry-run only applies to --push"),
        (["--repo-id", "no slash"], "--repo-id 'no slash' is not of the form owner/name"),
    ],
)
def test_bad_options_exit_2_with_one_sentence_before_writing(argv, message, run_dir, tmp_path, capsys):
    assert main(["export", "--run", str(run_dir), "--out", str(tmp_path / "ds"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "ds").exists()


def test_a_run_without_a_buffer_or_into_a_used_directory_is_one_sentence(run_dir, tmp_path, capsys):
    assert main(["export", "--run", str(tmp_path / "nothing"), "--out", str(tmp_path / "ds")]) == 2
    assert "holds no exploration buffer" in capsys.readouterr().err
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "x").write_text("keep")
    assert main(["export", "--run", str(run_dir), "--out", str(tmp_path / "used")]) == 2
    assert "exists and is not empty" in capsys.readouterr().err and (tmp_path / "used" / "x").read_text() == "keep"
    with pytest.raises(UserError, match="--push needs --repo-id"):
        ExportRequest(run=run_dir, out=tmp_path / "x", push=True)


# -- a DSRL run rolled out: every executed env step ------------------------------------------------------

DSRL_EPISODE, ROLLOUTS = 40, 2  # two 40-step episodes of task 58, chunks of 20 (the default query frequency)


@pytest.fixture(scope="module")
def dsrl_run(tmp_path_factory) -> Path:
    """A tiny finished ``tacex-dsrl train`` run on task 58: the small DDIM Diffusion policy steered by DSRL-SAC."""
    from policies import tiny as pf

    out = tmp_path_factory.mktemp("dsrl") / "run"
    args = ["train", "--task", "58", "--variant", "dsrl-sac", "--policy", str(pf.checkpoint("diffusion"))]
    args += ["--steps", "40", "--eval-every", "1000", "--eval-episodes", "0", "--checkpoint-every", "40"]
    args += ["--max-episode-steps", str(DSRL_EPISODE), "--batch-size", "2", "--utd", "1", "--warmup", "20"]
    assert main([*args, "--seed", "3", "--device", "cpu", "--no-progress", "--out", str(out)]) == 0
    assert (out / "steering_head" / "model.safetensors").is_file()
    return out


@pytest.mark.slow
@pytest.mark.libero
@pytest.mark.render
def test_a_dsrl_run_exports_every_executed_step_of_its_steering_heads_rollouts(dsrl_run, tmp_path, capsys):
    import numpy as np
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from policies import tiny as pf
    from policies.steering_head import SteeringHead

    capsys.readouterr()
    out = tmp_path / "ds"
    argv = ["export", "--run", str(dsrl_run), "--out", str(out), "--episodes", str(ROLLOUTS), "--seed", "5"]
    assert main([*argv, "--device", "cpu", "--repo-id", "u/dsrl", "--push", "--dry-run"]) == 0
    printed = capsys.readouterr().out.splitlines()
    frames = ROLLOUTS * DSRL_EPISODE  # the tiny policy never succeeds, so each episode runs to its limit
    assert printed[0].startswith(f"wrote {frames} DSRL rollout env steps in {ROLLOUTS} episodes at 20 fps")
    assert printed[1] == f"rolled out {ROLLOUTS} episodes of the steering head: 0 successful, env steps [40, 40]"
    assert printed[2].startswith("would upload to u/dsrl: ") and "meta/info.json (" in printed[2]
    ds = LeRobotDataset("u/dsrl", root=out)
    assert len(ds) == frames and ds.meta.total_episodes == ROLLOUTS and ds.fps == 20
    assert {"observation.images.image", "observation.images.wrist_image", "observation.tactile"} <= set(ds.features)
    assert [int(ds.meta.episodes[k]["length"]) for k in range(ROLLOUTS)] == [DSRL_EPISODE] * ROLLOUTS
    head = SteeringHead.from_pretrained(dsrl_run / "steering_head")
    decoder = pf.load_tiny("diffusion")
    decoder.instruction = ds[0]["task"]
    for i in range(frames):
        frame, t = ds[i], i % DSRL_EPISODE
        assert frame["episode_index"].item() == i // DSRL_EPISODE and frame["frame_index"].item() == t
        assert frame["action.chunk_step"].item() == t % 20
        assert frame["next.truncated"].item() == (t == DSRL_EPISODE - 1)
        if t % 20 == 0:  # a query: the head's w and the decoder's chunk, recomputed from the recorded observation
            obs = {
                "image": (frame["observation.images.image"].permute(1, 2, 0) * 255).round().byte().numpy(),
                "wrist_image": (frame["observation.images.wrist_image"].permute(1, 2, 0) * 255).round().byte().numpy(),
                "state": frame["observation.state"].numpy(),
                "tactile": frame["observation.tactile"].numpy(),
            }
            with torch.no_grad():
                w, _ = head(head.observation(obs), True)
            np.testing.assert_allclose(frame["action.noise"].numpy(), w[0].numpy(), atol=1e-5)
            chunk = decoder.decode(obs, head.noise_space.to_noise(frame["action.noise"][None]))[0].numpy()
        # the executed action is the chunk's action for this step (no cap in this run)
        np.testing.assert_allclose(frame["action"].numpy(), chunk[t % 20], atol=1e-4)
    # the episodes reset with seeds 5 and 6: different initial states
    assert not torch.equal(ds[0]["observation.state"], ds[DSRL_EPISODE]["observation.state"])


def test_episodes_need_a_dsrl_run_and_a_count_of_at_least_one(run_dir, tmp_path, capsys):
    assert main(["export", "--run", str(run_dir), "--out", str(tmp_path / "ds"), "--episodes", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--episodes rolls out a DSRL run's steering head" in err[0], err
    assert main(["export", "--run", str(run_dir), "--out", str(tmp_path / "ds"), "--episodes", "0"]) == 2
    assert "--episodes must be an integer >= 1" in capsys.readouterr().err
    (tmp_path / "dsrl" / "checkpoints").mkdir(parents=True)  # a run stopped before it wrote its head
    (tmp_path / "dsrl" / "config.json").write_text(json.dumps({"request": {"task": "libero_90/58", "policy": "x"}}))
    assert main(["export", "--run", str(tmp_path / "dsrl"), "--out", str(tmp_path / "ds"), "--episodes", "1"]) == 2
    assert "has no steering_head/" in capsys.readouterr().err
    (tmp_path / "dsrl" / "config.json").write_text("{")
    assert main(["export", "--run", str(tmp_path / "dsrl"), "--out", str(tmp_path / "ds"), "--episodes", "1"]) == 2
    assert "is not a readable `tacex-dsrl train` config" in capsys.readouterr().err
    assert not (tmp_path / "ds").exists()


def test_the_chunk_length_is_read_from_a_sac_or_a_ppo_run_config():
    assert run_query_frequency({"learner": {"train": {"query_frequency": 20}}, "run": {}}) == 20
    assert run_query_frequency({"learner": {"gamma": 0.999}, "run": {"query_frequency": 10}}) == 10  # dsrl-ppo
    assert run_query_frequency({"learner": {"train": {"query_frequency": 0}}}) is None
    assert run_query_frequency({}) is None
