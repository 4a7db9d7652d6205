"""Typed observations and batches used inside the learners."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch


class Observation(NamedTuple):
    """A learner observation; absent modalities are None.

    Args:
        image: uint8 RGB, (B, H, W, 3) channel-last as environments return it.
        tactile: float force map in newtons, (B, 32, 64, 3) (normal, shear, shear).
        state: float proprio / low-dimensional state, (B, d).
    """

    image: torch.Tensor | None = None
    tactile: torch.Tensor | None = None
    state: torch.Tensor | None = None

    def to(self, device: torch.device | str) -> "Observation":
        """Moves every present tensor to ``device``."""
        return Observation(*(None if x is None else x.to(device, non_blocking=True) for x in self))


class Batch(NamedTuple):
    """A minibatch of (chunk) transitions.

    Args:
        obs: Observation at the start of the transition.
        actions: Actions (DSRL: the noise w), (B, action_dim).
        rewards: Reward of the transition (a chunk's discounted sum), (B,).
        discounts: gamma**k for a transition of k env steps, (B,).
        dones: 1.0 where the transition ended in a terminal state, (B,).
        next_obs: Observation after the transition.
    """

    obs: Observation
    actions: torch.Tensor
    rewards: torch.Tensor
    discounts: torch.Tensor
    dones: torch.Tensor
    next_obs: Observation


@dataclass(frozen=True)
class ObservationSpec:
    """Which modalities a learner reads, and their shapes.

    Args:
        image_shape: (H, W, 3) or None for no camera.
        tactile_shape: (H, W, C) or None for no tactile map.
        state_dim: Size of the proprio state or None.
    """

    image_shape: tuple[int, int, int] | None = None
    tactile_shape: tuple[int, int, int] | None = None
    state_dim: int | None = None

    def __post_init__(self) -> None:
        if self.image_shape is None and self.tactile_shape is None and not self.state_dim:
            raise ValueError("an ObservationSpec needs at least one of image_shape, tactile_shape, state_dim")
