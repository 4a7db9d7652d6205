"""Typed, frozen configs. Defaults equal the paper's Table "Main hyperparameters".

Change a value with ``dataclasses.replace(cfg, field=value)``; nothing is
changed behind the caller's back.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from tacex_dsrl.errors import UserError


@dataclass(frozen=True)
class EncoderConfig:
    """Observation encoders: visual CNN, tactile MLP, proprio pass-through.

    The image and force-map shapes come from the ``ObservationSpec``: the
    learner's 64 px image is ``DSRLConfig.image_size``, the 32x64x3 map the env's.

    Args:
        cnn_channels: Channels of the four 3x3 conv layers (paper: 32,32,32,32).
        visual_latent_dim: Size of the visual feature v (paper: 50).
        tactile_hidden: Tactile encoder MLP widths (paper: 256,256).
        tactile_latent_dim: Size of the tactile feature iota (not in the table;
            50 to match the visual latent).
        frozen: The actor and critic read a frozen, randomly initialised
            encoder (`tacex_dsrl.networks.FrozenFeatures`) instead of training
            one: the authors' reward-free explorer; the CNN/MLP fields above
            are then unused. The curiosity ensemble shares those features.
        frozen_dim: Size of each frozen tactile / visual feature (the
            curiosity ensemble's own frozen encoder too; authors' probe: 64).
        normalize_state: Standardize the state by statistics fixed before
            training (`Encoder.set_state_statistics`; the offline phase uses
            its buffer's). Raw, the explore scenes' state spans centimetres
            beside tactile features of order 1.
    """

    cnn_channels: tuple[int, ...] = (32, 32, 32, 32)
    visual_latent_dim: int = 50
    tactile_hidden: tuple[int, ...] = (256, 256)
    tactile_latent_dim: int = 50  # not in the paper's table; matches visual_latent_dim
    frozen: bool = False
    frozen_dim: int = 64
    normalize_state: bool = False


@dataclass(frozen=True)
class SACConfig:
    """Soft actor-critic over encoded states.

    Args:
        actor_lr: Actor learning rate (paper: 1e-4).
        critic_lr: Critic (and encoder) learning rate (paper: 3e-4).
        temperature_lr: Entropy temperature alpha learning rate (paper: 3e-4).
        init_temperature: Initial alpha (MaxInfoRL / jaxrl default 1.0).
        target_entropy: None for the automatic choice -action_dim (paper: automatic).
        tau: Target-network smoothing (paper: 0.005).
        hidden: Actor and critic MLP widths (paper: 128,128,128).
        action_magnitude: Actions are tanh-squashed to +-this (paper: 1.0).
        log_std_min: Lower bound of the actor's log-std.
        log_std_max: Upper bound of the actor's log-std.
        backup_entropy: Put the entropy (and bonus) term in the critic target.
    """

    actor_lr: float = 1e-4
    critic_lr: float = 3e-4
    temperature_lr: float = 3e-4
    init_temperature: float = 1.0
    target_entropy: float | None = None
    tau: float = 0.005
    hidden: tuple[int, ...] = (128, 128, 128)
    action_magnitude: float = 1.0
    log_std_min: float = -5.0  # jaxrl NormalTanhPolicy bounds
    log_std_max: float = 2.0
    backup_entropy: bool = True


BONUS_MODES = ("maxinfo", "intrinsic")
AGGREGATIONS = ("log_ratio", "norm")
TARGET_FEATURES = ("frozen", "critic")


@dataclass(frozen=True)
class DynamicsConfig:
    """Ensemble dynamics model, its information gain, and the temperature lambda.

    Args:
        num_members: Ensemble size (paper: 5).
        hidden: Member MLP widths (paper: 256,256).
        lr: Dynamics learning rate (paper: 1e-3).
        weight_decay: AdamW weight decay (paper: 1e-4).
        predict_reward: Also predict the reward (paper: yes).
        lambda_lr: Learning rate of lambda (paper: 3e-4).
        init_lambda: Initial lambda (paper: 1.0).
        bonus: ``"maxinfo"``: eq. (4), lambda times the z-scored information
            gain in the critic target and the actor objective, lambda
            auto-tuned (the paper's DSRL-TacEx); ``"intrinsic"``: the
            z-scored information gain is added to the SAC reward, no lambda
            (the authors' reward-free explorer).
        aggregation: ``"norm"``: eq. (4)'s ||sigma^k||; ``"log_ratio"``: per
            modality the mean over dimensions of log(1 + (sigma_d / aleatoric_std)^2)
            (the authors' code).
        aleatoric_std: sigma_al of the log-ratio, in standardized target units
            (authors' code: 1e-3).
        targets: ``"frozen"``: the ensemble reads and predicts features of a
            frozen, randomly initialised encoder (stationary targets, as the
            authors' explorer; size ``EncoderConfig.frozen_dim``);
            ``"critic"``: the critic-trained encoder's.
        std_floor: Floor of the cumulative standard deviations that
            standardize ensemble inputs and targets.
    """

    num_members: int = 5
    hidden: tuple[int, ...] = (256, 256)
    lr: float = 1e-3
    weight_decay: float = 1e-4
    predict_reward: bool = True
    lambda_lr: float = 3e-4
    init_lambda: float = 1.0
    bonus: str = "maxinfo"
    # By measurement (README, experiments/results/README.md): on the main job's problem "norm" reached
    # 16.7% pad contact in the last 20% of 4000 steps against 13.3% for "log_ratio" (3 seeds, norm ahead on 2),
    # and it separated contact from free space at least as well (benchmarks/gain_separation.py).
    aggregation: str = "norm"
    aleatoric_std: float = 1e-3
    targets: str = "frozen"
    std_floor: float = 1e-2

    def __post_init__(self) -> None:
        for name, accepted in (("bonus", BONUS_MODES), ("aggregation", AGGREGATIONS), ("targets", TARGET_FEATURES)):
            if getattr(self, name) not in accepted:
                raise UserError(f"dynamics {name} {getattr(self, name)!r} is not one of {', '.join(accepted)}")
        if self.num_members < 2:
            raise UserError(f"an ensemble needs at least 2 members to disagree, got num_members={self.num_members}")
        if self.aleatoric_std <= 0 or self.std_floor <= 0:
            raise UserError(f"aleatoric_std and std_floor must be positive, got {self.aleatoric_std}, {self.std_floor}")


@dataclass(frozen=True)
class IQLConfig:
    """Implicit Q-learning (Kostrikov et al., 2022), the offline learner of the ``cpu`` preset.

    Args:
        expectile: tau of the value's expectile loss (IQL's locomotion setting: 0.7).
        temperature: beta of the advantage-weighted actor (IQL: 3.0).
        max_weight: Upper bound of the actor's weights exp(beta A) (IQL: 100).

    Raises:
        UserError: An expectile outside (0, 1), a negative temperature or a max weight <= 0.
    """

    expectile: float = 0.7
    temperature: float = 3.0
    max_weight: float = 100.0

    def __post_init__(self) -> None:
        if not 0.0 < self.expectile < 1.0:
            raise UserError(f"the IQL expectile must be in (0, 1), got {self.expectile!r}")
        if self.temperature < 0 or self.max_weight <= 0:
            raise UserError(
                f"the IQL temperature must be >= 0 and max_weight > 0, got {self.temperature!r}, {self.max_weight!r}"
            )


@dataclass(frozen=True)
class TrainConfig:
    """The schedule shared by every online learner.

    Args:
        batch_size: Minibatch size (paper: 256).
        discount: Per-env-step discount gamma (paper: 0.999); a chunk of k env
            steps is discounted by gamma**k.
        utd: Gradient steps per environment (chunk) step (paper: 20).
        warmup_steps: Env steps before updates start (paper: 500).
        query_frequency: Env steps per policy query, the chunk length (paper: 20).

    Raises:
        UserError: A batch size, UTD or query frequency below 1, a negative
            warm-up, or a discount outside (0, 1].
    """

    batch_size: int = 256
    discount: float = 0.999
    utd: int = 20
    warmup_steps: int = 500
    query_frequency: int = 20

    def __post_init__(self) -> None:
        for name in ("batch_size", "utd", "query_frequency"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise UserError(f"{name} must be an integer >= 1, got {getattr(self, name)!r}")
        if not isinstance(self.warmup_steps, int) or self.warmup_steps < 0:
            raise UserError(f"warmup_steps must be an integer >= 0, got {self.warmup_steps!r}")
        if not 0.0 < self.discount <= 1.0:
            raise UserError(f"discount must be in (0, 1], got {self.discount!r}")


@dataclass(frozen=True)
class LearnerConfig:
    """Everything a learner needs, one sub-config per component."""

    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    sac: SACConfig = field(default_factory=SACConfig)
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


def to_dict(cfg: Any) -> dict:
    """Returns a JSON-ready dict of a (nested) config dataclass."""
    return dataclasses.asdict(cfg)


def from_dict(cls: type, data: dict) -> Any:
    """Builds config ``cls`` from ``to_dict`` output, restoring tuples and nesting.

    Args:
        cls: The config dataclass to build.
        data: A dict as written by ``to_dict`` (for example read from JSON).

    Fields a config once had and no longer has (`REMOVED_FIELDS`) are
    dropped, so configs and steering heads written before still load.

    Raises:
        ValueError: If ``data`` has keys ``cls`` does not know.
    """
    names = {f.name: f for f in dataclasses.fields(cls)}
    data = {k: v for k, v in data.items() if k in names or k not in REMOVED_FIELDS.get(cls.__name__, ())}
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ValueError(f"unknown {cls.__name__} field(s) {unknown}; accepted: {sorted(names)}")
    kwargs = {}
    for key, value in data.items():
        ftype = names[key].type
        sub = _SUBCONFIGS.get(ftype if isinstance(ftype, str) else getattr(ftype, "__name__", ""))
        if sub is not None and isinstance(value, dict):
            value = from_dict(sub, value)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[key] = value
    return cls(**kwargs)


# config -> fields it had once and no longer reads; from_dict drops them from old files
REMOVED_FIELDS: dict[str, tuple[str, ...]] = {
    "EncoderConfig": ("image_size", "tactile_shape"),  # never read: the ObservationSpec carries both shapes
}

_SUBCONFIGS = {
    "EncoderConfig": EncoderConfig,
    "SACConfig": SACConfig,
    "DynamicsConfig": DynamicsConfig,
    "TrainConfig": TrainConfig,
}
