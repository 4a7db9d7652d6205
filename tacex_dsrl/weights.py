"""Modality weights (omega_v, omega_iota, omega_z) of the TacEx bonus, eq. (4)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from tacex_dsrl.errors import UserError

MODALITIES = ("visual", "tactile", "latent")  # the order of "--weights v,iota,z"


@dataclass(frozen=True)
class ModalityWeights:
    """Non-negative weights of each modality's disagreement in the bonus.

    Args:
        visual: omega_v, weight of the visual disagreement ||sigma^v||.
        tactile: omega_iota, weight of the tactile disagreement ||sigma^iota||.
        latent: omega_z, weight of the latent-state disagreement ||sigma^z||.
    """

    visual: float = 0.0
    tactile: float = 0.0
    latent: float = 0.0

    def __post_init__(self) -> None:
        for name in MODALITIES:
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                raise UserError(f"modality weight {name}={value!r} is invalid; weights must be finite and >= 0")

    @property
    def any(self) -> bool:
        """True if any modality contributes to the bonus."""
        return any(getattr(self, name) > 0 for name in MODALITIES)

    def __str__(self) -> str:
        return ",".join(f"{getattr(self, n):g}" for n in MODALITIES)


def parse_weights(text: str, require_bonus: bool = True) -> ModalityWeights:
    """Parses ``"omega_v,omega_iota,omega_z"`` as the CLI's ``--weights`` gives it.

    ``"1,1,0"`` means omega_v=1, omega_iota=1, omega_z=0.

    Args:
        text: Three comma-separated non-negative numbers.
        require_bonus: Refuse all-zero weights (a bonus was requested).

    Raises:
        UserError: One sentence naming the bad value and what is accepted.
    """
    accepted = 'three comma-separated non-negative numbers "omega_v,omega_iota,omega_z", e.g. "1,1,0"'
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 3:
        raise UserError(f"--weights {text!r} has {len(parts)} value(s); expected {accepted}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise UserError(f"--weights {text!r} is not numeric; expected {accepted}") from None
    if any(not math.isfinite(v) or v < 0 for v in values):
        raise UserError(f"--weights {text!r} has a negative or non-finite value; expected {accepted}")
    if require_bonus and not any(v > 0 for v in values):
        raise UserError(f"--weights {text!r} is all zero, so there is no bonus; expected at least one positive weight")
    return ModalityWeights(*values)
