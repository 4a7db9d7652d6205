"""Encoders, actor and critic.

The state is s = [z, iota, v]: z the proprio state (passed through as the
latent robot state), iota the tactile feature, v the visual feature.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import cast

import torch
from torch import nn
from torch.nn import functional as F

from tacex_dsrl.config import EncoderConfig, SACConfig
from tacex_dsrl.types import Observation, ObservationSpec, resize_uint8  # noqa: F401 (resize_uint8 re-exported)


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int, act: type[nn.Module] = nn.ReLU) -> nn.Sequential:
    """A plain MLP: Linear-act blocks, then a Linear head.

    Args:
        in_dim: Input size.
        hidden: Hidden widths.
        out_dim: Output size.
        act: Activation class.
    """
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers += [nn.Linear(d, h), act()]
        d = h
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


def symlog(x: torch.Tensor) -> torch.Tensor:
    """sign(x) log(1 + |x|): squashes force magnitudes spanning decades.

    Force maps are mostly zeros (symlog(0) = 0), so large inputs take the
    log only at their nonzero entries: a 128 x 6144 batch of maps was 30% of
    an exploration update's time when the log ran on every entry.
    """
    if x.numel() < 4096 or x.requires_grad:
        return torch.sign(x) * torch.log1p(x.abs())
    flat = x.reshape(-1)
    idx = flat.nonzero().squeeze(1)
    nz = flat.index_select(0, idx)
    return torch.zeros_like(flat).index_copy_(0, idx, torch.log1p(nz.abs()).copysign_(nz)).view_as(x)


def adam(
    params: Iterable[torch.Tensor], lr: float, weight_decay: float | None = None
) -> torch.optim.Adam | torch.optim.AdamW:
    """Adam, or AdamW with ``weight_decay``, stepping every parameter in one fused kernel.

    The same update rule as torch's default per-tensor loop (equal to it
    within float rounding, about 1e-7 after 60 steps); with a few dozen
    small tensors that loop's ten Python-level ops per tensor were a tenth of
    an exploration update on the CPU.

    Args:
        params: The parameters (on the CPU or a CUDA device: the fused kernel's devices).
        lr: Learning rate.
        weight_decay: AdamW's decoupled weight decay; None gives Adam.
    """
    if weight_decay is None:
        return torch.optim.Adam(params, lr=lr, fused=True)
    return torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay, fused=True)


def with_step_kernel(desc: dict, opt: torch.optim.Optimizer) -> dict:
    """A saved optimizer description (``checkpoint.optimizer_to_flat``) with ``opt``'s step kernel flags.

    Which kernel steps (fused, foreach, per tensor) belongs to the running
    code, not to the checkpoint: a checkpoint written before `adam` fused
    its steps resumes with the fused kernel, its state moved where that
    kernel wants it.
    """
    kernel = {k: opt.param_groups[0].get(k) for k in ("fused", "foreach")}
    return {**desc, "param_groups": [{**group, **kernel} for group in desc["param_groups"]]}


class VisualEncoder(nn.Module):
    """DrQ-style CNN: 4 conv 3x3 layers (first stride 2), linear, LayerNorm, tanh.

    Args:
        image_size: Side of the square input image.
        channels: Channels of the conv layers.
        latent_dim: Size of the output v.
    """

    def __init__(self, image_size: int, channels: tuple[int, ...], latent_dim: int) -> None:
        super().__init__()
        convs: list[nn.Module] = []
        c_in, side = 3, image_size
        for i, c in enumerate(channels):
            stride = 2 if i == 0 else 1
            convs += [nn.Conv2d(c_in, c, 3, stride=stride), nn.ReLU()]
            c_in, side = c, (side - 3) // stride + 1
        self.convs = nn.Sequential(*convs)
        self.head = nn.Sequential(nn.Linear(c_in * side * side, latent_dim), nn.LayerNorm(latent_dim), nn.Tanh())
        self.out_dim = latent_dim

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """Encodes uint8 images (B, H, W, 3) into v (B, latent_dim)."""
        x = image.permute(0, 3, 1, 2).float().div_(255.0).sub_(0.5)
        return self.head(self.convs(x).flatten(1))


class TactileEncoder(nn.Module):
    """MLP over the symlog force map, then LayerNorm and tanh.

    Args:
        shape: Force-map shape (H, W, C).
        hidden: MLP widths.
        latent_dim: Size of the output iota.
    """

    def __init__(self, shape: tuple[int, int, int], hidden: tuple[int, ...], latent_dim: int) -> None:
        super().__init__()
        self.net = nn.Sequential(mlp(math.prod(shape), hidden, latent_dim), nn.LayerNorm(latent_dim), nn.Tanh())
        self.out_dim = latent_dim

    def forward(self, tactile: torch.Tensor) -> torch.Tensor:
        """Encodes force maps (B, H, W, C) in newtons into iota (B, latent_dim)."""
        return self.net(symlog(tactile.float()).flatten(1))


class FrozenFeatures(nn.Module):
    """A randomly initialised encoder that never trains: the ensemble's stationary feature space.

    latent: the state itself; tactile: symlog map -> Linear -> tanh; visual:
    images of 64 px and more keep every second pixel first (for CPU time:
    pooling the batch cost more than the convs), then two 3x3 stride-2
    convs (16 channels, ReLU) -> Linear -> tanh.

    Args:
        spec: Observation modalities and shapes.
        dim: Size of the tactile and of the visual feature.
    """

    def __init__(self, spec: ObservationSpec, dim: int) -> None:
        super().__init__()
        self.spec = spec
        self.dims: dict[str, int] = {}
        self.tactile = self.visual = None
        if spec.state_dim:
            self.dims["latent"] = spec.state_dim
        if spec.tactile_shape is not None:
            self.tactile = nn.Sequential(nn.Linear(math.prod(spec.tactile_shape), dim), nn.Tanh())
            self.dims["tactile"] = dim
        if spec.image_shape is not None:
            self.stride = 2 if min(spec.image_shape[:2]) >= 64 else 1
            h, w = (-(-n // self.stride) for n in spec.image_shape[:2])
            side = lambda n: ((n - 3) // 2 + 1 - 3) // 2 + 1  # noqa: E731
            self.visual = nn.Sequential(
                nn.Conv2d(3, 16, 3, stride=2),
                nn.ReLU(),
                nn.Conv2d(16, 16, 3, stride=2),
                nn.ReLU(),
                nn.Flatten(),
                nn.Linear(16 * side(h) * side(w), dim),
                nn.Tanh(),
            )
            self.dims["visual"] = dim
        self.requires_grad_(False)

    @torch.no_grad()
    def forward(self, obs: Observation) -> dict[str, torch.Tensor]:
        """Modality name -> feature (B, dim), in the order latent, tactile, visual."""
        feats = {}
        if self.spec.state_dim:
            feats["latent"] = obs.require("state").float()
        if self.tactile is not None:
            feats["tactile"] = self._tactile(obs.require("tactile"))
        if self.visual is not None:
            image = obs.require("image")[:, :: self.stride, :: self.stride]
            feats["visual"] = self.visual(image.permute(0, 3, 1, 2).float().div(255.0).sub(0.5))
        return feats

    def _tactile(self, tactile: torch.Tensor) -> torch.Tensor:
        """tanh(Linear(symlog map)) of force maps (B, H, W, C), computing the Linear only for maps that sense force.

        Off contact a map is all zeros, and Linear(0) is its bias exactly. Most
        maps of an exploration batch are such maps; the symlog and the matmul over
        all of them were the largest cost of a CPU exploration update.
        """
        assert self.tactile is not None  # only called when the spec has a tactile map
        linear = cast(nn.Linear, self.tactile[0])
        flat = tactile.flatten(1)
        rows = flat.any(1).nonzero().squeeze(1)
        pre = linear.bias.expand(len(flat), -1).clone()
        if len(rows):
            pre[rows] = linear(symlog(flat.index_select(0, rows).float()))
        return torch.tanh(pre)


class Encoder(nn.Module):
    """Encodes an Observation into the per-modality features of s = [z, iota, v].

    Args:
        spec: Which modalities are present and their shapes.
        cfg: Encoder sizes.
    """

    state_mean: torch.Tensor  # buffers, present exactly when ``normalize_state``
    state_std: torch.Tensor

    def __init__(self, spec: ObservationSpec, cfg: EncoderConfig) -> None:
        super().__init__()
        self.spec = spec
        self.visual = None
        self.tactile = None
        self.frozen = FrozenFeatures(spec, cfg.frozen_dim) if cfg.frozen else None
        self.normalize_state = bool(cfg.normalize_state and spec.state_dim)
        if self.normalize_state:  # saved with the weights, so a loaded policy standardizes as it trained
            self.register_buffer("state_mean", torch.zeros(int(spec.state_dim or 0)))
            self.register_buffer("state_std", torch.ones(int(spec.state_dim or 0)))
        if self.frozen is not None:
            self.dims = dict(self.frozen.dims)
            self.out_dim = sum(self.dims.values())
            return
        if spec.image_shape is not None:
            self.visual = VisualEncoder(spec.image_shape[0], cfg.cnn_channels, cfg.visual_latent_dim)
        if spec.tactile_shape is not None:
            self.tactile = TactileEncoder(spec.tactile_shape, cfg.tactile_hidden, cfg.tactile_latent_dim)
        self.dims = {}
        if spec.state_dim:
            self.dims["latent"] = spec.state_dim
        if self.tactile is not None:
            self.dims["tactile"] = self.tactile.out_dim
        if self.visual is not None:
            self.dims["visual"] = self.visual.out_dim
        self.out_dim = sum(self.dims.values())

    def set_state_statistics(self, mean: torch.Tensor, std: torch.Tensor, floor: float = 1e-3) -> None:
        """Fixes the state's standardization (``normalize_state``): latent = (state - mean) / max(std, floor).

        Args:
            mean: Per-dimension mean (state_dim,), e.g. of an offline buffer's states.
            std: Per-dimension standard deviation (state_dim,).
            floor: Lower bound of the std, so that a constant dimension stays finite.

        Raises:
            ValueError: If the encoder does not normalize its state, or on a shape mismatch.
        """
        if not self.normalize_state:
            raise ValueError(
                "this encoder was built without normalize_state; build it with EncoderConfig(normalize_state=True)"
            )
        if mean.shape != self.state_mean.shape or std.shape != self.state_std.shape:
            raise ValueError(
                f"state statistics must have shape {tuple(self.state_mean.shape)}, got {tuple(mean.shape)}"
            )
        self.state_mean.copy_(mean)
        self.state_std.copy_(std.clamp_min(floor))

    def forward(self, obs: Observation) -> dict[str, torch.Tensor]:
        """Returns modality name -> feature, in the order latent, tactile, visual."""
        feats = self._features(obs)
        if self.normalize_state:
            feats["latent"] = (feats["latent"] - self.state_mean) / self.state_std
        return feats

    def _features(self, obs: Observation) -> dict[str, torch.Tensor]:
        if self.frozen is not None:
            return self.frozen(obs)
        feats = {}
        if self.spec.state_dim:
            feats["latent"] = obs.require("state").float()
        if self.tactile is not None:
            feats["tactile"] = self.tactile(obs.require("tactile"))
        if self.visual is not None:
            feats["visual"] = self.visual(obs.require("image"))
        return feats


def concat_features(feats: dict[str, torch.Tensor]) -> torch.Tensor:
    """s = [z, iota, v] as one tensor (B, sum of dims)."""
    return torch.cat(list(feats.values()), dim=-1)


class Actor(nn.Module):
    """Tanh-squashed Gaussian policy over the encoded state.

    Args:
        in_dim: Size of s.
        action_dim: Size of the action (DSRL: the noise w).
        cfg: Widths, log-std bounds and the action magnitude.
    """

    def __init__(self, in_dim: int, action_dim: int, cfg: SACConfig) -> None:
        super().__init__()
        self.net = mlp(in_dim, cfg.hidden, 2 * action_dim)
        self.log_std_min, self.log_std_max = cfg.log_std_min, cfg.log_std_max
        self.magnitude = cfg.action_magnitude

    def forward(self, s: torch.Tensor, deterministic: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Samples an action and its log-probability.

        Args:
            s: Encoded states (B, in_dim).
            deterministic: Return the squashed mean instead of a sample.

        Returns:
            (action (B, action_dim) within +-magnitude, log_prob (B,)).
        """
        mean, log_std = self._mean_log_std(s)
        if deterministic:
            u = mean
        else:
            u = mean + log_std.exp() * torch.randn_like(mean)
        log_prob = self._squashed_log_prob(u, mean, log_std)  # before tanh: keeps autograd's summation order
        return torch.tanh(u) * self.magnitude, log_prob

    def _mean_log_std(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.net(s).chunk(2, dim=-1)
        # Smooth bounds on log-std, as jaxrl's NormalTanhPolicy.
        return mean, self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (torch.tanh(log_std) + 1)

    def log_prob(self, s: torch.Tensor, actions: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
        """log pi(a|s) of given actions (B, action_dim): what behaviour cloning and IQL's actor maximise.

        Actions at the bounds are moved ``eps`` inside them (atanh is infinite there).
        """
        mean, log_std = self._mean_log_std(s)
        u = torch.atanh((actions / self.magnitude).clamp(-1.0 + eps, 1.0 - eps))
        return self._squashed_log_prob(u, mean, log_std)

    def _squashed_log_prob(self, u: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
        # Gaussian log-density of u, then the tanh change of variables (numerically stable form) and the scale.
        log_prob = (-0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - (2 * (math.log(2) - u - F.softplus(-2 * u))).sum(-1)
        return log_prob - u.new_tensor(math.log(self.magnitude)) * u.shape[-1]


class DoubleCritic(nn.Module):
    """Two Q-networks over [s, a].

    Args:
        in_dim: Size of s.
        action_dim: Size of a.
        hidden: MLP widths.
    """

    def __init__(self, in_dim: int, action_dim: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.q1 = mlp(in_dim + action_dim, hidden, 1)
        self.q2 = mlp(in_dim + action_dim, hidden, 1)

    def forward(self, s: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns (Q1, Q2), each (B,)."""
        x = torch.cat([s, a], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)
