"""``app.evaluate`` and the video size: requests, saved files kept, old steering heads, ``render_frame``."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from app.evaluate import VIDEO_SIZE, EvalRequest, output_path, run
from cli.eval import request_from_args
from cli.main import build_subcommand_parser, main
from policies.noise import NoiseSpace
from policies.steering_head import SteeringHead
from tacex_dsrl.config import EncoderConfig, SACConfig, from_dict
from tacex_dsrl.errors import UserError
from tacex_dsrl.types import ObservationSpec


def test_the_cli_builds_one_eval_request_with_a_watchable_video_size(tmp_path):
    args = build_subcommand_parser("eval").parse_args(
        ["--policy", "p", "--task", "58", "--video", str(tmp_path / "v.mp4")]
    )
    req = request_from_args(args)
    assert req.cfg.video_size == VIDEO_SIZE == 256 and req.video == tmp_path / "v.mp4"
    args = build_subcommand_parser("eval").parse_args(["--policy", "p", "--task", "58", "--video-size", "512"])
    assert request_from_args(args).cfg.video_size == 512
    assert output_path(req) == Path("runs/eval/libero_90-58-seed0.json")


def test_a_bad_video_size_is_one_sentence(tmp_path, capsys):
    assert (
        main(["eval", "--policy", "x", "--task", "58", "--video-size", "8", "--output", str(tmp_path / "o.json")]) == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "video size must be between 16 and 2048 pixels; got 8" in err[0], err


def test_an_existing_summary_or_video_is_kept_and_the_policy_never_loads(tmp_path):
    video = tmp_path / "v.mp4"
    video.write_bytes(b"keep")
    with pytest.raises(UserError, match="exists; pass --overwrite to replace it"):
        run(EvalRequest(policy="/never/loaded", task="58", output=tmp_path / "o.json", video=video))
    assert video.read_bytes() == b"keep" and not (tmp_path / "o.json").exists()
    with pytest.raises(UserError, match="unknown task '3'"):
        run(EvalRequest(policy="/never/loaded", task="3", output=tmp_path / "o.json"))
    with pytest.raises(UserError, match="--image-size must be >= 1"):
        EvalRequest(policy="p", task="58", image_size=0)


def test_a_steering_head_saved_with_the_removed_encoder_fields_still_loads(tmp_path):
    spec = ObservationSpec(image_shape=(16, 16, 3), tactile_shape=None, state_dim=8)
    SteeringHead(
        spec, NoiseSpace("tiled", 50, 32), EncoderConfig(cnn_channels=(4,)), SACConfig(hidden=(8,))
    ).save_pretrained(tmp_path)
    config = json.loads((tmp_path / "config.json").read_text())
    config["encoder"].update(image_size=64, tactile_shape=[32, 64, 3])  # as heads saved before the removal hold them
    (tmp_path / "config.json").write_text(json.dumps(config))
    head = SteeringHead.from_pretrained(tmp_path)
    assert head.encoder_cfg.cnn_channels == (4,) and head.spec == spec
    with pytest.raises(ValueError, match=r"unknown EncoderConfig field\(s\) \['bogus'\]"):
        from_dict(EncoderConfig, {"cnn_channels": [4], "bogus": 1})


@pytest.mark.slow
@pytest.mark.libero
@pytest.mark.render
def test_render_frame_is_the_upright_agent_view_at_any_size_and_leaves_the_policy_images_alone():
    import tasks

    env = tasks.make_env("libero_90/58", tactile=True, image_size=64, seed=0)
    try:
        obs, _ = env.reset(seed=0)
        small = env.unwrapped.render_frame(64)
        assert small.dtype == np.uint8 and small.shape == (64, 64, 3)
        np.testing.assert_array_equal(small, obs["image"][::-1, ::-1])  # the policy's camera, upright
        big = env.unwrapped.render_frame(256)
        assert big.shape == (256, 256, 3) and big.std() > 0
        # the same view: the big frame averaged down to 64 px is close to the small one
        assert np.abs(big.reshape(64, 4, 64, 4, 3).mean(axis=(1, 3)) - small).mean() < 12
        obs2, *_, info = env.step(np.zeros(7))
        assert not info["images_fresh"]
        np.testing.assert_array_equal(obs2["image"], obs["image"])  # no render was requested: the last policy frame
        env.unwrapped.request_images()
        env.unwrapped.render_frame(128)  # keeps the request
        obs3, *_, info = env.step(np.zeros(7))
        assert info["images_fresh"] and obs3["image"].shape == (64, 64, 3)
        np.testing.assert_array_equal(env.unwrapped.render_frame(64), obs3["image"][::-1, ::-1])
        with pytest.raises(ValueError, match="frame size 0 must be a positive int"):
            env.unwrapped.render_frame(0)
    finally:
        env.close()


@pytest.mark.slow
@pytest.mark.libero
@pytest.mark.render
def test_an_uncapped_eval_records_its_force_figures_behind_a_measure_only_wrapper(tmp_path):
    import tasks
    from app.evaluate import decoder_image_size, load, robust_env
    from policies.evaluation import EvalConfig, evaluate
    from tasks.safety import REFERENCE_FORCE, ForceCap

    assert main(["make-test-policy", "--type", "act", "--out", str(tmp_path / "act")]) == 0
    camera_map = "observation.images.image=image,observation.images.wrist_image=wrist"
    out = tmp_path / "eval.json"
    req = EvalRequest(
        policy=str(tmp_path / "act"),
        task="58",
        cfg=EvalConfig(episodes=1),
        max_episode_steps=10,
        camera_map=camera_map,
        tactile_noise="gaussian=0.2",  # a noisy sensor: forces for the wrapper to read in 10 steps
        output=out,
    )
    run(req)
    saved = json.loads(out.read_text())
    safety = saved["safety"]
    assert saved["max_contact_force"] is None and safety["enforced"] is False and safety["max_force"] == REFERENCE_FORCE
    assert safety["steps"] == 10 and safety["episodes"] == 1 and safety["interventions"] == 0
    assert safety["peak_force"][0] > 0
    # the same episode without the measuring wrapper (only the noise): the same result
    policy, head = load(req)
    size = decoder_image_size(policy)
    env = tasks.make_env("libero_90/58", tactile=True, image_size=size, seed=0, max_episode_steps=10)
    bare, cap = robust_env(env, "gaussian=0.2", None, 0)
    assert cap is None and not isinstance(bare, ForceCap)
    try:
        plain = evaluate(policy, bare, req.cfg, head, task="libero_90/58")
    finally:
        bare.close()
    assert [dataclasses.asdict(r) for r in plain.results] == saved["results"]
