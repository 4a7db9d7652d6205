"""Tactile corruption: each model does what it says, in the documented order, seeded; bad specs fail in one sentence.

The calibrated deadband denoiser (``denoise=K``): noise-only maps read zero, a real contact's taxels pass, the tare
removes an offset, a clean sensor passes unchanged, it sees the raw run's noise draws, and it resumes bit for bit.
"""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from tacex_dsrl.errors import UserError
from tasks.tactile_noise import (
    ORDER,
    TactileNoise,
    TactileNoiseConfig,
    calibrate,
    denoise,
    draw_sensor,
    parse_noise_spec,
    wrap_tactile_noise,
)

SHAPE = (32, 64, 3)


class ForceMapEnv(gym.Env):
    """A stand-in sensor that always reads ``value`` newtons (and reports it as the peak too)."""

    def __init__(self, value: np.ndarray | float = 1.0, peak: bool = False) -> None:
        self.value = np.broadcast_to(np.asarray(value, np.float32), SHAPE).copy()
        self.peak = peak
        self.observation_space = spaces.Dict(
            {
                "tactile": spaces.Box(-np.inf, np.inf, SHAPE, np.float32),
                "state": spaces.Box(-np.inf, np.inf, (2,), np.float32),
            }
        )
        self.action_space = spaces.Box(-1, 1, (1,), np.float32)

    def _obs(self):
        info = {"tactile_peak": 2 * self.value} if self.peak else {}
        return {"tactile": self.value.copy(), "state": np.zeros(2, np.float32)}, info

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._obs()

    def step(self, action):
        obs, info = self._obs()
        return obs, 0.0, False, False, info


def readings(env: gym.Env, steps: int, seed: int | None = 0) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    out = [obs["tactile"]]
    for _ in range(steps):
        out.append(env.step(np.zeros(1))[0]["tactile"])
    return np.stack(out)


def test_gaussian_noise_is_zero_mean_with_the_given_std_per_taxel_and_step():
    x = readings(TactileNoise(ForceMapEnv(1.0), "gaussian=0.05"), 200) - 1.0
    assert abs(x.mean()) < 1e-3
    assert x.std() == pytest.approx(0.05, rel=0.01)
    # independent across steps and taxels: no correlation between neighbours in time or space
    assert abs(np.corrcoef(x[1:].ravel(), x[:-1].ravel())[0, 1]) < 0.01
    assert abs(np.corrcoef(x[:, :, 1:].ravel(), x[:, :, :-1].ravel())[0, 1]) < 0.01


def test_gain_scales_each_pad_by_one_factor_drawn_with_the_given_std():
    ratios = []
    for seed in range(300):
        x = readings(TactileNoise(ForceMapEnv(2.0), "gain=0.1"), 3, seed=seed) / 2.0
        left, right = x[:, :, :32], x[:, :, 32:]
        for pad in (left, right):
            assert np.ptp(pad) < 1e-6, "one factor for every taxel, channel and step of a pad"
        ratios.append((left[0, 0, 0, 0], right[0, 0, 0, 0]))
    ratios = np.array(ratios)
    assert ratios.mean() == pytest.approx(1.0, abs=5 * 0.1 / np.sqrt(ratios.size))  # 5 standard errors
    assert ratios.std() == pytest.approx(0.1, rel=0.1)
    assert abs(np.corrcoef(ratios[:, 0], ratios[:, 1])[0, 1]) < 0.15, "the pads' gains are independent"


def test_step_drift_random_walks_from_zero():
    x = readings(TactileNoise(ForceMapEnv(0.0), "drift=0.01:step"), 100)
    assert np.all(x[0] == 0.0), "a seeded reset starts the offset at zero"
    steps = np.diff(x, axis=0)
    assert steps.std() == pytest.approx(0.01, rel=0.02)
    assert x[100].var() == pytest.approx(100 * 0.01**2, rel=0.1), "variance grows linearly: a random walk"
    assert abs(np.corrcoef(steps[1:].ravel(), steps[:-1].ravel())[0, 1]) < 0.01, "independent increments"


def test_episode_drift_is_constant_within_an_episode_and_walks_at_each_reset():
    env = TactileNoise(ForceMapEnv(0.0), "drift=0.01:episode")
    first = readings(env, 5)
    assert np.ptp(first, axis=0).max() == 0.0
    assert first[0].std() == pytest.approx(0.01, rel=0.05), "one increment at the seeded reset"
    later = [readings(env, 2, seed=None) for _ in range(24)]  # unseeded resets: the same sensor, drifting on
    assert all(np.ptp(ep, axis=0).max() == 0.0 for ep in later)
    assert later[-1][0].var() == pytest.approx(25 * 0.01**2, rel=0.1)


def test_dead_taxels_read_zero_on_every_channel_and_stay_dead():
    env = TactileNoise(ForceMapEnv(1.0), "dead=0.02,gaussian=0.1,drift=0.05")
    x = readings(env, 20)
    dead = np.all(x == 0.0, axis=(0, 3))
    assert dead.sum() == round(0.02 * 32 * 64)
    assert np.all(x[:, dead] == 0.0) and np.all(x[:, ~dead] != 0.0)
    again = readings(env, 3, seed=None)  # an unseeded reset keeps the sensor
    np.testing.assert_array_equal(np.all(again == 0.0, axis=(0, 3)), dead)
    other = readings(env, 1, seed=5)
    assert not np.array_equal(np.all(other == 0.0, axis=(0, 3)), dead), "another seed, another broken sensor"


def test_saturation_clips_every_channel_at_the_force_limit():
    value = np.zeros(SHAPE, np.float32)
    value[..., 0], value[..., 1], value[..., 2] = 8.0, -7.0, 3.0
    x = readings(TactileNoise(ForceMapEnv(value), "saturate=5.0"), 2)
    assert np.all(x[..., 0] == 5.0) and np.all(x[..., 1] == -5.0) and np.all(x[..., 2] == 3.0)
    noisy = readings(TactileNoise(ForceMapEnv(value), "saturate=5.0,gaussian=1.0"), 50)
    assert noisy.max() == 5.0 and noisy.min() == -5.0


def test_composition_order_gain_drift_gaussian_saturate_dead():
    assert ORDER == ("gain", "drift", "gaussian", "saturate", "dead")
    # gain multiplies the true force only, not the offset or the read-out noise added after it
    for seed in range(5):
        env = TactileNoise(ForceMapEnv(0.0), "gain=0.9,drift=0.02:episode,gaussian=0.01")
        x = readings(env, 50, seed=seed)
        assert np.ptp(env.sensor.gains) > 0.05
        for pad in (x[:, :, :32], x[:, :, 32:]):
            assert np.diff(pad, axis=0).std() == pytest.approx(0.01 * np.sqrt(2), rel=0.03)
            assert pad[0].std() == pytest.approx(np.hypot(0.02, 0.01), rel=0.05)
    # saturation comes after gain, drift and noise; dead taxels after all of them
    env = TactileNoise(ForceMapEnv(4.0), "gain=0.5,drift=1.0,gaussian=1.0,saturate=5.0,dead=0.1")
    x = readings(env, 30)
    assert x.max() == 5.0 and x.min() == -5.0
    dead = env.sensor.dead
    assert np.all(x[:, dead] == 0.0)
    # the whole chain by hand on one step
    env = TactileNoise(ForceMapEnv(3.0), "gain=0.3,drift=0.2:episode,saturate=3.1,dead=0.05")
    (x,) = readings(env, 0)
    g = np.repeat(env.sensor.gains, 32)[None, :, None]
    expected = np.where(env.sensor.dead[..., None], 0.0, np.clip(3.0 * g + env.sensor.offset, -3.1, 3.1))
    np.testing.assert_allclose(x, expected, rtol=1e-6)


def test_same_seed_same_noise_other_seed_other_noise():
    spec = "gaussian=0.05,gain=0.1,drift=0.01:step,dead=0.02,saturate=5.0"
    a = readings(TactileNoise(ForceMapEnv(1.0), spec), 10, seed=3)
    b = readings(TactileNoise(ForceMapEnv(1.0), spec), 10, seed=3)
    c = readings(TactileNoise(ForceMapEnv(1.0), spec), 10, seed=4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    # a first reset without a seed uses the wrapper's seed
    d = readings(TactileNoise(ForceMapEnv(1.0), spec, seed=3), 10, seed=None)
    np.testing.assert_array_equal(a, d)


def test_resume_from_sensor_state_continues_bit_for_bit():
    spec = "gaussian=0.05,gain=0.1,drift=0.01:step,dead=0.02"
    env = TactileNoise(ForceMapEnv(1.0), spec)
    whole = readings(env, 10)
    env = TactileNoise(ForceMapEnv(1.0), spec)
    readings(env, 4)
    state = json.loads(json.dumps(env.get_sensor_state()))  # as a checkpoint's state.json keeps it
    resumed = TactileNoise(ForceMapEnv(1.0), spec, seed=99)
    resumed.reset(seed=1)
    resumed.set_sensor_state(state)
    rest = np.stack([resumed.step(np.zeros(1))[0]["tactile"] for _ in range(6)])
    np.testing.assert_array_equal(rest, whole[5:])


def test_peak_map_is_corrupted_by_the_same_sensor():
    env = TactileNoise(ForceMapEnv(1.0, peak=True), "gain=0.2,dead=0.05,saturate=1.5")
    _, info = env.reset(seed=0)
    obs, _, _, _, info = env.step(np.zeros(1))
    g = np.repeat(env.sensor.gains, 32)[None, :, None]
    np.testing.assert_allclose(
        info["tactile_peak"],
        np.where(env.sensor.dead[..., None], 0, np.clip(2 * g * np.ones(SHAPE), -1.5, 1.5)),
        rtol=1e-6,
    )
    np.testing.assert_array_equal(info["tactile_peak"] == 0, obs["tactile"] == 0)


def test_spec_parses_in_any_order_and_round_trips():
    cfg = parse_noise_spec("gaussian=0.05,gain=0.1,drift=0.01:step,dead=0.02,saturate=5.0")
    assert cfg == TactileNoiseConfig(gaussian=0.05, gain=0.1, drift=0.01, drift_mode="step", dead=0.02, saturate=5.0)
    assert parse_noise_spec(" saturate = 5 , drift=0.01:episode ") == TactileNoiseConfig(
        drift=0.01, drift_mode="episode", saturate=5.0
    )
    assert parse_noise_spec(cfg.to_spec()) == cfg
    assert parse_noise_spec("none") == parse_noise_spec("") == TactileNoiseConfig()
    assert not TactileNoiseConfig().active and parse_noise_spec("drift=0.1").drift_mode == "step"
    cfg = parse_noise_spec("gaussian=0.1,calib=100,denoise=4")
    assert cfg == TactileNoiseConfig(gaussian=0.1, denoise=4.0, calib=100) and parse_noise_spec(cfg.to_spec()) == cfg
    assert parse_noise_spec("denoise=3").active and parse_noise_spec("denoise=3").to_spec() == "denoise=3"


@pytest.mark.parametrize(
    "spec, says",
    [
        ("gaussian", "is not KEY=VALUE"),
        ("noise=0.1", "unknown tactile noise 'noise'"),
        ("gaussian=abc", "'abc' is not a number"),
        ("gaussian=-0.1", "must be a finite number >= 0"),
        ("gaussian=0.1,gaussian=0.2", "given twice"),
        ("drift=0.01:hourly", "drift mode 'hourly'"),
        ("dead=1.0", "fraction in [0, 1)"),
        ("saturate=0", "force limit > 0"),
        ("gain=nan", "finite number"),
        ("denoise=-1", "must be a deadband > 0"),
        ("denoise=abc", "'abc' is not a number"),
        ("gaussian=0.1,calib=16", "add denoise=K"),
        ("denoise=4,calib=1", "whole number of readings >= 2"),
        ("denoise=4,calib=2.5", "must be a whole number"),
        ("denoise=4,denoise=3", "given twice"),
    ],
)
def test_bad_specs_say_one_sentence(spec, says):
    with pytest.raises(UserError) as err:
        parse_noise_spec(spec)
    message = str(err.value)
    assert says in message and "\n" not in message and message.count(". ") == 0


def test_no_spec_leaves_the_env_unwrapped_and_a_non_tactile_env_is_refused():
    env = ForceMapEnv()
    assert wrap_tactile_noise(env, "none") is env and wrap_tactile_noise(env, None) is env
    assert isinstance(wrap_tactile_noise(env, "dead=0.1"), TactileNoise)
    plain = ForceMapEnv()
    plain.observation_space = spaces.Dict({"state": plain.observation_space["state"]})
    with pytest.raises(UserError, match="tactile=True"):
        TactileNoise(plain, "gaussian=0.1")


def test_exploration_scene_sees_noise_while_its_contact_metrics_stay_true():
    pytest.importorskip("mujoco")
    import tasks
    from tasks.explore.scripted import ScriptedGrasp

    def run(wrapped: bool):
        env = tasks.make_env("explore/single", images=False, start_xy_range=0.0)
        env = TactileNoise(env, "gaussian=0.05,dead=0.1") if wrapped else env
        obs, _ = env.reset(seed=1)
        grasp = ScriptedGrasp(env.unwrapped, 0)
        grasp.reset()
        rows = []
        for _ in range(ScriptedGrasp.LENGTH):
            obs, _, _, _, info = env.step(grasp(obs))
            rows.append(
                (
                    obs["tactile"],
                    env.unwrapped.reader.read_pair(env.unwrapped.data),
                    info["pad_contact"][0],
                    obs["state"],
                )
            )
        env.close()
        return rows

    clean, noisy = run(False), run(True)
    assert any(r[2] for r in clean), "the scripted grasp reaches pad contact"
    for (c_obs, c_true, c_pad, c_state), (n_obs, n_true, n_pad, n_state) in zip(clean, noisy):
        np.testing.assert_array_equal(c_obs, c_true)
        assert c_pad == n_pad
        # the grasp follows the state, which the noise leaves alone: the same physics, only the sensor reads differently
        np.testing.assert_array_equal(c_state, n_state)
        np.testing.assert_array_equal(n_true, c_true)
        assert np.abs(n_obs - n_true).std() > 0.02


def contact_map(force: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """A pad contact: ``force`` newtons on the normal channel of a patch of isolated taxels per pad."""
    value = np.zeros(SHAPE, np.float32)
    patch = np.zeros(SHAPE[:2], bool)
    patch[8:20:3, 4:28:4] = patch[8:20:3, 36:60:4] = True
    value[patch, 0] = force
    return value, patch


def test_denoiser_zeroes_noise_only_maps_and_keeps_a_contacts_taxels():
    raw = readings(TactileNoise(ForceMapEnv(0.0), "gaussian=0.05"), 50)
    assert np.mean(raw != 0) > 0.99, "without the denoiser free-space noise reads everywhere"
    free = readings(TactileNoise(ForceMapEnv(0.0), "gaussian=0.05,denoise=5"), 50)
    assert np.count_nonzero(free) <= 5, "5 calibrated stds: about one element in a million passes"
    value, patch = contact_map(0.5)
    x = readings(TactileNoise(ForceMapEnv(value), "gaussian=0.05,denoise=4"), 50)
    assert np.all(x[:, patch, 0] != 0), "0.5 N is 10 stds: every contact taxel passes on every step"
    assert x[:, patch, 0].mean() == pytest.approx(0.5, abs=0.01), "and keeps its force"
    assert np.mean(x[:, ~patch] != 0) < 1e-3 and np.mean(x[:, patch, 1:] != 0) < 1e-3
    # a contact within the deadband is lost: the denoiser cannot see below the noise
    weak, patch = contact_map(0.1)
    assert np.mean(readings(TactileNoise(ForceMapEnv(weak), "gaussian=0.05,denoise=4"), 20)[:, patch, 0] != 0) < 0.1


def test_denoiser_calibrates_the_noise_std_per_taxel_and_tares_the_offset():
    cfg = TactileNoiseConfig(gaussian=0.05, drift=0.2, denoise=4, calib=400)
    rng = np.random.default_rng(0)
    sensor = draw_sensor(cfg, SHAPE, 2, rng)
    sensor.offset[:] = rng.normal(0, 0.2, SHAPE).astype(np.float32)
    cal = calibrate(cfg, sensor, SHAPE, rng)
    np.testing.assert_allclose(cal.mean, sensor.offset, atol=5 * 0.05 / np.sqrt(400))
    assert cal.std.mean() == pytest.approx(0.05, rel=0.01) and cal.std.std() < 0.005
    x = rng.normal(0, 0.3, SHAPE).astype(np.float32)
    y = x - cal.mean
    np.testing.assert_array_equal(denoise(x, cfg, cal), np.where(np.abs(y) > 4 * cal.std, y, 0))
    # per episode drift without read-out noise: the tare at each reset removes it exactly
    value, patch = contact_map(0.5)
    env = TactileNoise(ForceMapEnv(value), "drift=0.2:episode,denoise=4")
    for seed in (0, None, None):
        x = readings(env, 3, seed=seed)
        assert np.abs(env.sensor.offset).mean() > 0.1
        np.testing.assert_allclose(x, np.broadcast_to(value, x.shape), atol=1e-6)
    # dead taxels stay zero; a clean sensor's map passes unchanged
    cfg = TactileNoiseConfig(dead=0.1, gaussian=0.05, denoise=4)
    sensor = draw_sensor(cfg, SHAPE, 2, rng)
    assert np.all(calibrate(cfg, sensor, SHAPE, rng).std[sensor.dead] == 0)
    np.testing.assert_array_equal(readings(TactileNoise(ForceMapEnv(value), "denoise=4"), 3), np.stack([value] * 4))


def test_denoiser_sees_the_raw_runs_noise_and_is_seeded():
    value, _ = contact_map(0.3)
    raw_env, dn_env = (
        TactileNoise(ForceMapEnv(value), "gaussian=0.1"),
        TactileNoise(ForceMapEnv(value), "gaussian=0.1,denoise=3"),
    )
    raw, dn = readings(raw_env, 20, seed=7), readings(dn_env, 20, seed=7)
    passed = dn != 0
    assert 0.001 < passed.mean() < 0.1
    tare = dn_env.calibration.mean
    np.testing.assert_allclose(dn[passed], (raw - tare)[passed], atol=1e-6)
    assert np.all(np.abs(raw - tare)[~passed] <= 3 * np.broadcast_to(dn_env.calibration.std, raw.shape)[~passed])
    again = readings(TactileNoise(ForceMapEnv(value), "gaussian=0.1,denoise=3"), 20, seed=7)
    other = readings(TactileNoise(ForceMapEnv(value), "gaussian=0.1,denoise=3"), 20, seed=8)
    np.testing.assert_array_equal(dn, again)
    assert not np.array_equal(dn, other)


def test_denoised_sensor_resumes_bit_for_bit():
    spec = "gaussian=0.05,drift=0.01:step,dead=0.02,denoise=3"
    value, _ = contact_map(0.3)
    env = TactileNoise(ForceMapEnv(value), spec)
    whole, after = readings(env, 10), readings(env, 4, seed=None)
    env = TactileNoise(ForceMapEnv(value), spec)
    readings(env, 4)
    state = json.loads(json.dumps(env.get_sensor_state()))
    resumed = TactileNoise(ForceMapEnv(value), spec, seed=99)
    resumed.reset(seed=1)
    resumed.set_sensor_state(state)
    rest = np.stack([resumed.step(np.zeros(1))[0]["tactile"] for _ in range(6)])
    np.testing.assert_array_equal(rest, whole[5:])
    np.testing.assert_array_equal(readings(resumed, 4, seed=None), after)  # the next reset recalibrates alike


def test_denoiser_in_the_exploration_scene_reads_zero_in_free_space_and_keeps_pad_contact():
    pytest.importorskip("mujoco")
    import tasks
    from tasks.explore.scripted import ScriptedGrasp

    env = TactileNoise(tasks.make_env("explore/single", images=False, start_xy_range=0.0), "gaussian=0.05,denoise=4")
    obs, _ = env.reset(seed=1)
    grasp = ScriptedGrasp(env.unwrapped, 0)
    grasp.reset()
    free, kept = [], []
    for _ in range(ScriptedGrasp.LENGTH):
        obs, _, _, _, info = env.step(grasp(obs))
        true = env.unwrapped.reader.read_pair(env.unwrapped.data)
        if not np.any(true):
            free.append(np.count_nonzero(obs["tactile"]))
        elif info["pad_contact"][0]:
            kept.append(np.mean(obs["tactile"][true[..., 0] != 0, 0] != 0))
    env.close()
    assert len(free) > 10 and len(kept) > 10, "the scripted grasp has free-space and pad-contact steps"
    assert np.mean(free) < 5, "of 6144 values, free-space noise passes a handful at most"
    assert np.mean(kept) > 0.9, "the grasp's taxels (about 0.3 N, 6 stds) pass"


@pytest.mark.slow
@pytest.mark.libero
def test_libero_task_tactile_and_peak_are_corrupted():
    pytest.importorskip("libero")
    import tasks

    env = TactileNoise(tasks.make_env("libero_90/58", tactile=True, images="never"), "gaussian=0.05,dead=0.05")
    obs, info = env.reset(seed=0)
    assert obs["tactile"].shape == SHAPE and info["tactile_peak"].shape == SHAPE
    obs, _, _, _, info = env.step(np.zeros(7))
    true = env.unwrapped.read_tactile()
    dead = env.sensor.dead
    assert np.all(obs["tactile"][dead] == 0.0) and np.all(info["tactile_peak"][dead] == 0.0)
    assert (obs["tactile"][~dead] - true[~dead]).std() == pytest.approx(0.05, rel=0.1)
    env.close()
