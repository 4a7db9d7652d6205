"""DrQ's image augmentation (Kostrikov et al.) as a batch transform.

Pad the image by ``pad`` pixels with edge replication and crop back at a
random offset, independently per sample and independently for s and s'.
`tacex_dsrl.learner.DrQLearner` is SAC with this transform in its update.
"""

from __future__ import annotations

import torch

from tacex_dsrl.types import Batch, Observation


def random_shift(images: torch.Tensor, pad: int = 4, generator: torch.Generator | None = None) -> torch.Tensor:
    """Randomly shifts uint8 images (B, H, W, C) by up to ``pad`` pixels.

    Replicate-padding is index clamping, so the padded batch is two
    ``index_select`` calls on the uint8 images and each sample's crop is a view
    of it: no float copy, no rounding back. On the CPU this was 2.9x faster than
    padding a float copy with ``F.pad`` and gathering the crops with advanced
    indexing (``benchmarks/drq_shift.py``), with equal output for equal offsets.

    Args:
        images: Channel-last uint8 batch.
        pad: Maximum shift in pixels.
        generator: Optional torch generator for the offsets.

    Returns:
        Shifted images of the same shape and dtype.
    """
    b, h, w, _ = images.shape
    dx = torch.randint(0, 2 * pad + 1, (b,), generator=generator, device=images.device).tolist()
    dy = torch.randint(0, 2 * pad + 1, (b,), generator=generator, device=images.device).tolist()
    rows = (torch.arange(h + 2 * pad, device=images.device) - pad).clamp_(0, h - 1)
    cols = (torch.arange(w + 2 * pad, device=images.device) - pad).clamp_(0, w - 1)
    padded = images.index_select(1, rows).index_select(2, cols)
    return torch.stack([padded[i, y : y + h, x : x + w] for i, (x, y) in enumerate(zip(dx, dy, strict=True))])


def shift_batch(batch: Batch, pad: int = 4) -> Batch:
    """DrQ's batch transform: s and s' images randomly shifted, independently; a batch without images unchanged.

    Args:
        batch: A minibatch.
        pad: Maximum shift in pixels.
    """
    if batch.obs.image is None:
        return batch

    def aug(obs: Observation) -> Observation:
        return obs._replace(image=random_shift(obs.require("image"), pad))

    return batch._replace(obs=aug(batch.obs), next_obs=aug(batch.next_obs))
