"""DrQ: SAC whose images are randomly shifted in every update (Kostrikov et al.).

The augmentation is DrQ's: pad the image by ``pad`` pixels with edge
replication and crop back at a random offset, independently per sample and
independently for s and s'. Everything else is `SACLearner`.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from tacex_dsrl.config import LearnerConfig
from tacex_dsrl.learner import SACLearner
from tacex_dsrl.types import Batch, Observation, ObservationSpec


def random_shift(images: torch.Tensor, pad: int = 4, generator: torch.Generator | None = None) -> torch.Tensor:
    """Randomly shifts uint8 images (B, H, W, C) by up to ``pad`` pixels.

    Args:
        images: Channel-last uint8 batch.
        pad: Maximum shift in pixels.
        generator: Optional torch generator for the offsets.

    Returns:
        Shifted images of the same shape and dtype.
    """
    b, h, w, _ = images.shape
    x = F.pad(images.permute(0, 3, 1, 2).float(), (pad,) * 4, mode="replicate")
    dx = torch.randint(0, 2 * pad + 1, (b,), generator=generator, device=images.device)
    dy = torch.randint(0, 2 * pad + 1, (b,), generator=generator, device=images.device)
    rows = (dy[:, None] + torch.arange(h, device=images.device)[None])  # (B, H)
    cols = (dx[:, None] + torch.arange(w, device=images.device)[None])  # (B, W)
    batch = torch.arange(b, device=images.device)[:, None, None]
    out = x.permute(0, 2, 3, 1)[batch, rows[:, :, None], cols[:, None, :]]
    return out.round().to(images.dtype)


class DrQLearner(SACLearner):
    """SAC with DrQ's random-shift image augmentation.

    Args:
        spec: Observation modalities and shapes (needs an image).
        action_dim: Size of the action.
        cfg: Learner configuration (default: paper sizes).
        device: Torch device.
        pad: Shift range in pixels (DrQ: 4 at 84 px).
    """

    kind = "drq"

    def __init__(self, spec: ObservationSpec, action_dim: int, cfg: LearnerConfig | None = None,
                 device: str | torch.device = "cpu", pad: int = 4) -> None:
        if spec.image_shape is None:
            raise ValueError("DrQ augments images; build it with an ObservationSpec that has image_shape")
        super().__init__(spec, action_dim, cfg or LearnerConfig(), device)
        self.pad = pad

    def augment(self, batch: Batch) -> Batch:
        """The batch with s and s' images randomly shifted, independently."""
        def aug(obs: Observation) -> Observation:
            return obs._replace(image=random_shift(obs.image, self.pad))

        return batch._replace(obs=aug(batch.obs), next_obs=aug(batch.next_obs))
