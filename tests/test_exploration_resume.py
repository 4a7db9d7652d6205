"""A stopped exploration run resumes from its checkpoint and equals its uninterrupted twin."""

import dataclasses

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco")

import tasks  # noqa: E402
from tacex_dsrl.config import DynamicsConfig, EncoderConfig, LearnerConfig, SACConfig, TrainConfig  # noqa: E402
from tacex_dsrl.exploration import make_buffer, read_log, run_exploration, spec_of  # noqa: E402
from tacex_dsrl.learner import MaxInfoSACLearner  # noqa: E402
from tacex_dsrl.weights import parse_weights  # noqa: E402

CFG = LearnerConfig(
    encoder=EncoderConfig(frozen=True, frozen_dim=8),
    sac=SACConfig(hidden=(16, 16)),
    dynamics=DynamicsConfig(num_members=3, hidden=(16,), bonus="intrinsic"),
    train=TrainConfig(batch_size=16, discount=0.99, utd=1, warmup_steps=40, query_frequency=1),
)
STEPS, EVERY = 200, 60


class Crash(RuntimeError):
    pass


def _run(tmp, crash_at=None, noise=None):
    torch.manual_seed(0)
    env = tasks.make_env("explore/single", images=False, max_episode_steps=25, seed=0)
    if noise is not None:
        from tasks.tactile_noise import wrap_tactile_noise

        env = wrap_tactile_noise(env, noise, seed=1)
    if crash_at is not None:
        step, count = env.step, [0]

        def crashing(action):
            count[0] += 1
            if count[0] > crash_at:
                raise Crash("killed")
            return step(action)

        env.step = crashing
    spec = spec_of(env.observation_space, ("tactile", "state"))
    learner = MaxInfoSACLearner(spec, 4, parse_weights("0,1,0"), CFG)
    buffer = make_buffer(spec, 4, 1, STEPS, seed=0)
    log = run_exploration(
        env,
        learner,
        buffer,
        STEPS,
        CFG.train,
        seed=3,
        checkpoint_dir=tmp / "ckpt",
        checkpoint_every=EVERY,
        log_every=20,
    )
    return learner, buffer, log


def test_a_run_killed_after_a_checkpoint_resumes_to_the_same_numbers(tmp_path):
    twin_learner, twin_buffer, twin_log = _run(tmp_path / "twin")
    with pytest.raises(Crash):
        _run(tmp_path / "stopped", crash_at=140)
    assert (tmp_path / "stopped" / "ckpt" / "state.json").exists()
    learner, buffer, log = _run(tmp_path / "stopped")
    for name, array in twin_buffer.fields.items():
        np.testing.assert_array_equal(array, buffer.fields[name], err_msg=name)
    probe = twin_buffer.sample(8)
    assert torch.equal(twin_learner.act(probe.obs, deterministic=True), learner.act(probe.obs, deterministic=True))
    # updates follow every transition from the one that completes the warm-up on (the rollout core's rule)
    assert twin_log.grad_steps == log.grad_steps == STEPS - CFG.train.warmup_steps + 1
    assert twin_log.history == log.history and len(log.history) == (STEPS - CFG.train.warmup_steps) // 20 + 1


@pytest.mark.slow
def test_a_noisy_sensor_resumes_with_its_drift_and_noise_stream(tmp_path):
    noise = "gaussian=0.05,drift=0.02:step,dead=0.05"
    twin_learner, twin_buffer, _ = _run(tmp_path / "twin", noise=noise)
    with pytest.raises(Crash):
        _run(tmp_path / "stopped", crash_at=140, noise=noise)
    _, buffer, _ = _run(tmp_path / "stopped", noise=noise)
    np.testing.assert_array_equal(twin_buffer.fields["obs/tactile"], buffer.fields["obs/tactile"])
    clean = _run(tmp_path / "clean")[1]
    assert not np.array_equal(clean.fields["obs/tactile"], buffer.fields["obs/tactile"])  # the noise is on


def test_the_log_is_read_back_from_the_buffer_and_flags_agree_with_the_env(tmp_path):
    _, buffer, log = _run(tmp_path / "run")
    again = read_log(buffer)
    np.testing.assert_array_equal(again.pad_contact, log.pad_contact)
    assert log.episode_starts.sum() == STEPS // 25 and log.episode_starts[0]
    # a pad contact is a hand contact the pads sense; never the other way round
    assert not (log.pad_contact & ~log.touched).any()
    assert np.all(buffer.fields["rewards"][:STEPS] == 0.0)


def test_a_checkpoint_from_other_settings_is_refused(tmp_path):
    with pytest.raises(Crash):
        _run(tmp_path / "r", crash_at=140)
    env = tasks.make_env("explore/single", images=False, max_episode_steps=25, seed=0)
    spec = spec_of(env.observation_space, ("tactile", "state"))
    learner = MaxInfoSACLearner(spec, 4, parse_weights("0,1,0"), CFG)
    with pytest.raises(ValueError, match="another buffer"):
        run_exploration(
            env,
            learner,
            make_buffer(spec, 4, 1, STEPS * 2),
            STEPS * 2,
            CFG.train,
            checkpoint_dir=tmp_path / "r" / "ckpt",
            checkpoint_every=EVERY,
        )
    other = dataclasses.replace(CFG, sac=SACConfig(hidden=(8,)))
    with pytest.raises(ValueError, match="different"):
        run_exploration(
            env,
            MaxInfoSACLearner(spec, 4, parse_weights("0,1,0"), other),
            make_buffer(spec, 4, 1, STEPS),
            STEPS,
            CFG.train,
            checkpoint_dir=tmp_path / "r" / "ckpt",
            checkpoint_every=EVERY,
        )


def test_a_capped_run_resumes_with_its_force_figures(tmp_path):
    from tasks.safety import ForceCap

    def run(tmp, crash_at=None):
        torch.manual_seed(0)
        env = ForceCap(tasks.make_env("explore/single", images=False, max_episode_steps=25, seed=0), 0.5)
        if crash_at is not None:
            step, count = env.env.step, [0]

            def crashing(action):
                count[0] += 1
                if count[0] > crash_at:
                    raise Crash("killed")
                return step(action)

            env.env.step = crashing
        spec = spec_of(env.observation_space, ("tactile", "state"))
        learner = MaxInfoSACLearner(spec, 4, parse_weights("0,1,0"), CFG)
        buffer = make_buffer(spec, 4, 1, STEPS, seed=0)
        run_exploration(
            env, learner, buffer, STEPS, CFG.train, seed=3, checkpoint_dir=tmp / "ckpt", checkpoint_every=EVERY
        )
        return env.stats(), buffer

    twin, twin_buffer = run(tmp_path / "twin")
    with pytest.raises(Crash):
        run(tmp_path / "stopped", crash_at=140)
    resumed, buffer = run(tmp_path / "stopped")
    np.testing.assert_array_equal(twin_buffer.fields["obs/tactile"], buffer.fields["obs/tactile"])
    assert twin["steps"] == STEPS and twin["episodes"] == STEPS // 25
    assert resumed == twin  # without the counts in the checkpoint, steps would be 200 - 125 = 75
