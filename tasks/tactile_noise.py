"""Tactile corruption models: a seeded gymnasium wrapper for every env with a ``tactile`` force map.

`TactileNoise` corrupts ``obs["tactile"]`` (and ``info["tactile_peak"]``
where the env reports one, as the LIBERO tasks do) of any env whose
observation is a dict holding a ``(rows, cols, 3)`` force map in newtons:
the tactile LIBERO-90 tasks (``tasks.make_env("libero_90/58", tactile=True)``)
and the exploration scenes (``tasks.make_env("explore/single")``), both
``(32, 64, 3)``: left pad columns 0-31, right pad 32-63; channels normal,
shear, shear. The env's own ``info`` (``pad_contact``, ``touched``, ...) is
computed from the true forces and is left untouched: the metrics keep
measuring real contact while the agent sees the corrupted sensor.

Corruptions (a `TactileNoiseConfig`; each is off at 0 / None), applied in this
order, the order a reading passes through a real sensor's chain:

1. **gain**: each pad's map is multiplied by its own factor
   ``max(0, 1 + gain * N(0, 1))`` (a miscalibrated transducer);
2. **drift**: a per-taxel, per-channel offset is added; it starts at zero and
   random-walks by ``drift * N(0, 1)`` newtons per step (``drift_mode="step"``)
   or once per episode, at each reset (``"episode"``);
3. **gaussian**: i.i.d. ``gaussian * N(0, 1)`` newtons per taxel, channel and
   step (read-out noise);
4. **saturate**: every channel is clipped to ``[-saturate, saturate]`` newtons
   (the read-out's range);
5. **dead**: a fixed random set of ``round(dead * rows * cols)`` taxels reads
   zero on all channels (broken taxels: nothing, not even noise, gets through).

Denoiser (``denoise=K``, optionally ``calib=N``): the host's
per-taxel noise model, applied to the corrupted reading before the agent sees
it. It is calibrated, not told the noise level: at every reset (each episode
starts with the hand in free space, as a robot tares its sensor) it reads the
unloaded sensor ``calib`` times (the corruption chain above on a zero force
map: the current gains, drift offset, dead set, fresh read-out noise) and
estimates each taxel's and channel's mean ``mu`` (the tare) and std ``s``.
A reading then becomes ``x - mu`` where ``|x - mu| > K * s`` and exactly 0
elsewhere (a calibrated deadband), so free-space noise reads zero and a
contact above the noise passes, minus the tare. It is per taxel on purpose:
the exploration scenes' pads have isolated taxel sites (64 per pad, spread over
the 32 x 32 cells with empty cells between them), so a spatial average would
dilute a contact as much as the noise. On a noise-free sensor ``s = 0`` and
the deadband passes every nonzero reading unchanged. The calibration draws from
its own stream, so the denoised run sees exactly the noise draws of the raw run
with the same seed (a paired comparison).

Seeding. The wrapper owns a numpy Generator. A reset that gets a seed (or the
first reset, which falls back to the wrapper's ``seed``) reseeds it from
``SeedSequence(seed, spawn_key=(SEED_SALT,))``, independent of the env's own
streams, and redraws the sensor: the pad gains, the dead-taxel set and a zero
drift offset. Resets without a seed keep the sensor (the gains, the dead
taxels and the drift offset carry over: it is the same sensor, one episode
later). So a run whose resets are seeded as before is reproducible bit for
bit, noise included.

``info["tactile_peak"]`` (LIBERO: per taxel, the reading of largest
magnitude since the last render) goes through the same gain, drift offset,
saturation and dead set as the step's reading, with its own Gaussian draw.

Example:
    >>> env = TactileNoise(tasks.make_env("explore/single", images=False),
    ...                    parse_noise_spec("gaussian=0.05,dead=0.02"), seed=0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import gymnasium as gym
import numpy as np

from tacex_dsrl.errors import UserError

DRIFT_MODES = ("step", "episode")
ORDER = ("gain", "drift", "gaussian", "saturate", "dead")  # the order `corrupt` applies them in
DENOISE_KEYS = ("denoise", "calib")  # the denoiser's settings, applied after `ORDER`
CALIB_SALT = 1  # second spawn key of the calibration stream, beside SEED_SALT
SEED_SALT = 0x7AC7  # spawn key of the wrapper's stream: distinct from the env's own use of the same seed
SPEC_HELP = (
    "a comma-separated list of gaussian=STD, gain=STD, drift=STD[:step|:episode], dead=FRACTION in [0, 1), "
    "saturate=NEWTONS > 0 (or 'none'), and the calibrated deadband denoise=K > 0 stds [calib=READINGS >= 2], "
    "such as 'gaussian=0.05,gain=0.1,drift=0.01:step,dead=0.02,saturate=5.0,denoise=4'"
)


@dataclass(frozen=True)
class TactileNoiseConfig:
    """Corruption levels of a tactile sensor (all off by default).

    Args:
        gaussian: Std (N) of the i.i.d. read-out noise per taxel, channel and step.
        gain: Std of each pad's multiplicative gain error (factor ``1 + gain * N(0, 1)``, floored at 0).
        drift: Std (N) of one random-walk increment of the per-taxel calibration offset.
        drift_mode: ``"step"`` (an increment every step) or ``"episode"`` (one per reset).
        dead: Fraction of taxels that read zero, in [0, 1).
        saturate: Force limit (N) every channel is clipped to, or None for no limit.
        denoise: Deadband of the denoiser in calibrated noise stds per taxel and channel (0: no denoiser).
        calib: Free-space readings the denoiser's calibration takes at each reset.
    """

    gaussian: float = 0.0
    gain: float = 0.0
    drift: float = 0.0
    drift_mode: str = "step"
    dead: float = 0.0
    saturate: float | None = None
    denoise: float = 0.0
    calib: int = 64

    def __post_init__(self) -> None:
        for name in ("gaussian", "gain", "drift"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise UserError(f"tactile noise {name}={value!r} must be a finite number >= 0")
        if self.drift_mode not in DRIFT_MODES:
            raise UserError(f"tactile noise drift mode {self.drift_mode!r} is not one of {', '.join(DRIFT_MODES)}")
        if not (isinstance(self.dead, (int, float)) and 0.0 <= self.dead < 1.0):
            raise UserError(f"tactile noise dead={self.dead!r} must be a fraction in [0, 1)")
        if self.saturate is not None and not (
            isinstance(self.saturate, (int, float)) and math.isfinite(self.saturate) and self.saturate > 0
        ):
            raise UserError(f"tactile noise saturate={self.saturate!r} must be a force limit > 0 newtons")
        if not (isinstance(self.denoise, (int, float)) and math.isfinite(self.denoise) and self.denoise >= 0):
            raise UserError(f"tactile denoise={self.denoise!r} must be a deadband > 0 in noise stds (0: off)")
        if isinstance(self.calib, bool) or not isinstance(self.calib, int) or self.calib < 2:
            raise UserError(f"tactile denoise calib={self.calib!r} must be a whole number of readings >= 2")
        if not self.denoise and self.calib != TactileNoiseConfig.calib:
            raise UserError("tactile denoise calib= sets the denoiser's calibration: add denoise=K, such as denoise=4")

    @property
    def active(self) -> bool:
        """True if any corruption is on."""
        return any((self.gaussian, self.gain, self.drift, self.dead, self.denoise)) or self.saturate is not None

    def to_spec(self) -> str:
        """The spec string `parse_noise_spec` reads back into this config ("none" if nothing is on)."""
        parts = [f"gaussian={self.gaussian:g}"] if self.gaussian else []
        parts += [f"gain={self.gain:g}"] if self.gain else []
        parts += [f"drift={self.drift:g}:{self.drift_mode}"] if self.drift else []
        parts += [f"dead={self.dead:g}"] if self.dead else []
        parts += [f"saturate={self.saturate:g}"] if self.saturate is not None else []
        parts += [f"denoise={self.denoise:g}"] if self.denoise else []
        parts += [f"calib={self.calib}"] if self.calib != TactileNoiseConfig.calib else []
        return ",".join(parts) or "none"


def _number(key: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UserError(f"tactile noise {key}={text!r} is not a number; the spec is {SPEC_HELP}") from None
    return value


def _whole(key: str, text: str) -> int:
    value = _number(key, text)
    if not value.is_integer():
        raise UserError(f"tactile denoise {key}={text!r} must be a whole number; the spec is {SPEC_HELP}")
    return int(value)


def parse_noise_spec(text: str | None) -> TactileNoiseConfig:
    """Parses a ``--tactile-noise`` spec such as ``"gaussian=0.05,gain=0.1,drift=0.01:step,dead=0.02,saturate=5.0"``.

    Keys may come in any order, each at most once; ``""`` or ``"none"`` turns
    everything off. ``drift=STD`` alone random-walks per step. ``denoise=K``
    (with ``calib=N``) adds the calibrated deadband denoiser.

    Args:
        text: The spec.

    Returns:
        The config.

    Raises:
        UserError: One sentence naming the bad part and what is accepted.
    """
    text = (text or "").strip()
    if text.lower() in ("", "none"):
        return TactileNoiseConfig()
    values: dict[str, Any] = {}
    for part in text.split(","):
        key, sep, value = (s.strip() for s in part.partition("="))
        if not sep or not key or not value:
            raise UserError(f"tactile noise spec part {part.strip()!r} is not KEY=VALUE; the spec is {SPEC_HELP}")
        if key not in (*ORDER, *DENOISE_KEYS):
            raise UserError(f"unknown tactile noise {key!r}; the spec is {SPEC_HELP}")
        if key in values:
            raise UserError(f"tactile noise {key!r} is given twice in {text!r}; give each corruption once")
        if key == "drift":
            value, _, mode = value.partition(":")
            values["drift_mode"] = mode.strip() or "step"
            if values["drift_mode"] not in DRIFT_MODES:
                raise UserError(
                    f"tactile noise drift mode {mode.strip()!r} is not one of {', '.join(DRIFT_MODES)}; "
                    "write drift=STD:step or drift=STD:episode"
                )
        if key == "calib":
            values[key] = _whole(key, value)
        else:
            values[key] = None if key == "saturate" and value.lower() == "none" else _number(key, value)
    return TactileNoiseConfig(**values)


@dataclass
class SensorState:
    """What the corrupted sensor carries from step to step (drawn at a seeded reset).

    Args:
        gains: (n_pads,) multiplicative gain of each pad.
        offset: (rows, cols, channels) drift offset in newtons.
        dead: (rows, cols) bool, True where a taxel reads zero.
    """

    gains: np.ndarray
    offset: np.ndarray
    dead: np.ndarray


def draw_sensor(
    cfg: TactileNoiseConfig, shape: tuple[int, int, int], n_pads: int, rng: np.random.Generator
) -> SensorState:
    """A fresh sensor: per-pad gains, the dead-taxel set, a zero drift offset.

    Args:
        cfg: Corruption levels.
        shape: (rows, cols, channels) of the force map.
        n_pads: Pads side by side along the columns.
        rng: The wrapper's generator.
    """
    rows, cols, _ = shape
    gains = np.maximum(0.0, 1.0 + cfg.gain * rng.standard_normal(n_pads)) if cfg.gain else np.ones(n_pads)
    dead = np.zeros(rows * cols, bool)
    n_dead = int(round(cfg.dead * rows * cols))
    if n_dead:
        dead[rng.choice(rows * cols, size=n_dead, replace=False)] = True
    return SensorState(gains.astype(np.float32), np.zeros(shape, np.float32), dead.reshape(rows, cols))


def walk_drift(cfg: TactileNoiseConfig, sensor: SensorState, rng: np.random.Generator) -> None:
    """One random-walk increment of the drift offset, in place (nothing if drift is off)."""
    if cfg.drift:
        sensor.offset += (cfg.drift * rng.standard_normal(sensor.offset.shape)).astype(np.float32)


def corrupt(reading: np.ndarray, cfg: TactileNoiseConfig, sensor: SensorState, rng: np.random.Generator) -> np.ndarray:
    """One corrupted reading, the corruptions in `ORDER` (gain, drift, gaussian, saturate, dead).

    Args:
        reading: (rows, cols, channels) true force map in newtons.
        cfg: Corruption levels.
        sensor: The sensor's gains, offset and dead set.
        rng: Draws the Gaussian read-out noise.

    Returns:
        A new float32 map.
    """
    x = np.asarray(reading, np.float32)
    n_pads = len(sensor.gains)
    cols = x.shape[1] // n_pads
    x = x * np.repeat(sensor.gains, cols)[None, :, None]
    if cfg.drift:
        x = x + sensor.offset
    if cfg.gaussian:
        x = x + (cfg.gaussian * rng.standard_normal(x.shape)).astype(np.float32)
    if cfg.saturate is not None:
        x = np.clip(x, -cfg.saturate, cfg.saturate)
    if cfg.dead:
        x = np.where(sensor.dead[..., None], np.float32(0.0), x)
    return x.astype(np.float32)


@dataclass
class Calibration:
    """The denoiser's free-space statistics of one sensor, per taxel and channel.

    Args:
        mean: (rows, cols, channels) tare in newtons.
        std: (rows, cols, channels) read-out noise std in newtons.
    """

    mean: np.ndarray
    std: np.ndarray


def calibrate(
    cfg: TactileNoiseConfig, sensor: SensorState, shape: tuple[int, int, int], rng: np.random.Generator
) -> Calibration:
    """The denoiser's tare and noise std from ``cfg.calib`` unloaded readings of the sensor as it is now.

    Each reading is what the hand in free space reads: `corrupt` of a zero force
    map (this sensor's gains, drift offset and dead set; fresh read-out noise from
    ``rng``).

    Args:
        cfg: Corruption levels and the denoiser's ``calib``.
        sensor: The sensor (its offset does not walk during the calibration).
        shape: (rows, cols, channels) of the force map.
        rng: The calibration stream (not the sensor's, so the sensor's noise draws do not depend on it).
    """
    zero = np.zeros(shape, np.float32)
    readings = np.stack([corrupt(zero, cfg, sensor, rng) for _ in range(cfg.calib)])
    return Calibration(readings.mean(0).astype(np.float32), readings.std(0, ddof=1).astype(np.float32))


def denoise(reading: np.ndarray, cfg: TactileNoiseConfig, calibration: Calibration) -> np.ndarray:
    """The denoiser: subtract the tare and zero every value within ``cfg.denoise`` calibrated stds of it.

    Args:
        reading: (rows, cols, channels) corrupted force map in newtons.
        cfg: The denoiser's deadband ``denoise``.
        calibration: The tare and noise std (`calibrate`).

    Returns:
        A new float32 map: ``x - mean`` where it exceeds ``denoise * std`` in magnitude, else 0.
    """
    y = np.asarray(reading, np.float32) - calibration.mean
    return np.where(np.abs(y) > cfg.denoise * calibration.std, y, np.float32(0.0)).astype(np.float32)


class TactileNoise(gym.Wrapper):
    """Corrupts an env's tactile force map (see the module docstring for the models, their order and seeding).

    Args:
        env: An env with a dict observation holding ``key``, shape (rows, cols, channels).
        cfg: The corruption levels, or a spec string for `parse_noise_spec`.
        seed: Seed of the sensor stream when the first reset gets none.
        n_pads: Pads side by side along the map's columns (2: left, right).
        key: The observation key of the force map.

    Raises:
        UserError: The env has no such force map.
    """

    def __init__(
        self, env: gym.Env, cfg: TactileNoiseConfig | str, seed: int = 0, n_pads: int = 2, key: str = "tactile"
    ) -> None:
        super().__init__(env)
        self.cfg = parse_noise_spec(cfg) if isinstance(cfg, str) else cfg
        space = getattr(env.observation_space, "spaces", {}).get(key)
        if space is None or len(space.shape) != 3 or space.shape[1] % n_pads:
            raise UserError(
                f"tactile noise needs an env whose observation has a '{key}' force map of shape "
                f"(rows, cols, channels) with cols divisible by {n_pads}; build the env with tactile=True"
            )
        self.shape, self.n_pads, self.key, self.seed = tuple(space.shape), n_pads, key, seed
        self.rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SEED_SALT,)))
        self.sensor = draw_sensor(self.cfg, self.shape, n_pads, self.rng)
        self.calib_rng = self._calibration_stream(seed)
        self.calibration: Calibration | None = None
        self._seeded = False

    @staticmethod
    def _calibration_stream(seed: int) -> np.random.Generator:
        return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SEED_SALT, CALIB_SALT)))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Resets the env; a seed (or the first reset) reseeds and redraws the sensor; the denoiser recalibrates.

        Returns:
            (obs, info) of the env, the reading corrupted (and denoised).
        """
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None or not self._seeded:
            s = self.seed if seed is None else seed
            self.rng = np.random.default_rng(np.random.SeedSequence(s, spawn_key=(SEED_SALT,)))
            self.sensor, self._seeded = draw_sensor(self.cfg, self.shape, self.n_pads, self.rng), True
            self.calib_rng = self._calibration_stream(s)
        if self.cfg.drift_mode == "episode":
            walk_drift(self.cfg, self.sensor, self.rng)
        if self.cfg.denoise:
            self.calibration = calibrate(self.cfg, self.sensor, self.shape, self.calib_rng)
        return self._apply(obs, info)

    def step(self, action):
        """Steps the env and corrupts the new reading; returns (obs, reward, terminated, truncated, info)."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.cfg.drift_mode == "step":
            walk_drift(self.cfg, self.sensor, self.rng)
        obs, info = self._apply(obs, info)
        return obs, reward, terminated, truncated, info

    def _apply(self, obs: dict, info: dict) -> tuple[dict, dict]:
        if not self.cfg.active:
            return obs, info
        obs = {**obs, self.key: self._read(obs[self.key])}
        if info.get("tactile_peak") is not None:
            info = {**info, "tactile_peak": self._read(info["tactile_peak"])}
        return obs, info

    def _read(self, reading: np.ndarray) -> np.ndarray:
        x = corrupt(reading, self.cfg, self.sensor, self.rng)
        if self.cfg.denoise:
            if self.calibration is None:
                raise UserError("the tactile denoiser reads a sensor that was never reset; call reset() first")
            x = denoise(x, self.cfg, self.calibration)
        return x

    def get_sensor_state(self) -> dict:
        """The sensor, its generators and the denoiser's calibration as JSON-ready values, for exact resume.

        Arrays are lists of exact float32 values; ``calibration`` is None before the first reset or without a denoiser.
        """
        cal = self.calibration
        return {
            "rng": self.rng.bit_generator.state,
            "calib_rng": self.calib_rng.bit_generator.state,
            "calibration": None if cal is None else {"mean": cal.mean.tolist(), "std": cal.std.tolist()},
            "seeded": self._seeded,
            **{f.name: getattr(self.sensor, f.name).tolist() for f in fields(SensorState)},
        }

    def set_sensor_state(self, state: dict) -> None:
        """Restores what `get_sensor_state` returned (also after a JSON round trip)."""
        self.rng.bit_generator.state = state["rng"]
        if "calib_rng" in state:  # absent in checkpoints written before the denoiser existed
            self.calib_rng.bit_generator.state = state["calib_rng"]
        cal = state.get("calibration")
        self.calibration = (
            None if cal is None else Calibration(*(np.array(cal[k], np.float32) for k in ("mean", "std")))
        )
        self._seeded = bool(state["seeded"])
        self.sensor = SensorState(
            np.array(state["gains"], np.float32), np.array(state["offset"], np.float32), np.array(state["dead"], bool)
        )


def wrap_tactile_noise(env: gym.Env, spec: str | TactileNoiseConfig | None, seed: int = 0) -> gym.Env:
    """``env`` behind a `TactileNoise` for ``spec``, or ``env`` itself when the spec turns nothing on.

    The CLI's ``--tactile-noise SPEC`` calls this on each env it builds.

    Args:
        env: A tactile env.
        spec: A spec string, a config, or None.
        seed: Seed of the sensor stream when the first reset gets none.
    """
    cfg = spec if isinstance(spec, TactileNoiseConfig) else parse_noise_spec(spec)
    return TactileNoise(env, cfg, seed=seed) if cfg.active else env
