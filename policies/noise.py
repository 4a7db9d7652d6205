"""Noise action spaces: how a steering head's action w becomes the VLA's initial noise.

A frozen flow-matching or DDIM policy starts sampling from noise of shape
(chunk_len, noise_dim) (π0: 50 x 32). DSRL lets a small policy choose that noise:

* ``tiled``: w is one noise_dim vector repeated over the whole chunk, as in
  dsrl_pi0 and the paper's setup (w has 32 dims for π0);
* ``full``: w is the whole chunk's noise, flattened (50 * 32 dims for π0).

Either way w lies in the box [-magnitude, magnitude]^dim, the range the SAC
actor's tanh squashing gives (``SACConfig.action_magnitude``, paper: 1.0).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

KINDS = ("tiled", "full")


@dataclass(frozen=True)
class NoiseSpace:
    """The steering head's action space over a decoder's initial noise.

    Args:
        kind: ``"tiled"`` or ``"full"``.
        chunk_len: Length of the VLA's noise (and action) chunk.
        noise_dim: Width of one noise step (π0: max_action_dim = 32).
        magnitude: Bound of w; the steering head's tanh maps into +-magnitude.
    """

    kind: str
    chunk_len: int
    noise_dim: int
    magnitude: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"noise space {self.kind!r} is unknown; accepted: {', '.join(KINDS)}")
        if self.chunk_len < 1 or self.noise_dim < 1 or not self.magnitude > 0:
            raise ValueError(
                f"noise space needs chunk_len, noise_dim >= 1 and magnitude > 0; got "
                f"{self.chunk_len}, {self.noise_dim}, {self.magnitude}"
            )

    @property
    def dim(self) -> int:
        """Size of the steering action w."""
        return self.noise_dim if self.kind == "tiled" else self.chunk_len * self.noise_dim

    @property
    def noise_shape(self) -> tuple[int, int]:
        """Shape of one initial noise, (chunk_len, noise_dim)."""
        return (self.chunk_len, self.noise_dim)

    def to_noise(self, w: torch.Tensor) -> torch.Tensor:
        """Maps steering actions w (B, dim) to the decoder's noise (B, chunk_len, noise_dim).

        Args:
            w: Steering actions within +-magnitude.

        Raises:
            ValueError: If w's last dimension is not ``dim``.
        """
        if w.ndim != 2 or w.shape[-1] != self.dim:
            raise ValueError(f"a {self.kind} noise action must have shape (B, {self.dim}); got {tuple(w.shape)}")
        if self.kind == "tiled":
            return w[:, None, :].expand(-1, self.chunk_len, -1)
        return w.reshape(-1, self.chunk_len, self.noise_dim)

    def squash(self, u: torch.Tensor) -> torch.Tensor:
        """Bounds unconstrained values into the space: magnitude * tanh(u).

        Args:
            u: Any real tensor (for example a Gaussian sample of shape (B, dim)).
        """
        return self.magnitude * torch.tanh(u)

    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Random steering actions: tanh-squashed standard Gaussians, (batch_size, dim).

        Args:
            batch_size: Number of actions.
            generator: Optional torch RNG for reproducible draws.
        """
        return self.squash(torch.randn(batch_size, self.dim, generator=generator))
