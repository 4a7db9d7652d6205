"""Per-modality epistemic disagreement and the TacEx bonus of eq. (4).

bonus(s, a) = lambda * (omega_v ||sigma^v|| + omega_iota ||sigma^iota|| + omega_z ||sigma^z||)

sigma^k is the standard deviation across ensemble members of the predicted
next-state features of modality k (member axis first), ||.|| the Euclidean
norm over that modality's dimensions.
"""

from __future__ import annotations

from typing import Mapping

import torch

from tacex_dsrl.weights import MODALITIES, ModalityWeights


def member_std(pred: torch.Tensor) -> torch.Tensor:
    """Disagreement sigma across members.

    Args:
        pred: Predictions, shape (members, batch, dim).

    Returns:
        Population standard deviation over members, shape (batch, dim).
    """
    return pred.std(dim=0, unbiased=False)


def modality_disagreement(preds: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """||sigma^k|| for each modality k present in ``preds``.

    Args:
        preds: Modality name -> member predictions (members, batch, dim).

    Returns:
        Modality name -> norm of the member std, shape (batch,).
    """
    return {k: member_std(p).norm(dim=-1) for k, p in preds.items()}


def weighted_disagreement(sigmas: Mapping[str, torch.Tensor], weights: ModalityWeights) -> torch.Tensor:
    """omega_v ||sigma^v|| + omega_iota ||sigma^iota|| + omega_z ||sigma^z|| (no lambda).

    A modality with weight 0 contributes nothing, whatever its disagreement;
    a modality with positive weight must be present in ``sigmas``.

    Args:
        sigmas: Modality name -> ||sigma^k||, shape (batch,).
        weights: The modality weights omega.

    Raises:
        ValueError: If a weighted modality has no disagreement to weight.
    """
    total = None
    for name in MODALITIES:
        w = getattr(weights, name)
        if w == 0:
            continue
        if name not in sigmas:
            raise ValueError(
                f"weight omega_{name}={w:g} asks for {name} disagreement, but the learner has no {name} modality; "
                f"available: {sorted(sigmas)}"
            )
        term = w * sigmas[name]
        total = term if total is None else total + term
    if total is None:
        ref = next(iter(sigmas.values()))
        return torch.zeros_like(ref)
    return total


def tacex_bonus(
    sigmas: Mapping[str, torch.Tensor], weights: ModalityWeights, lam: torch.Tensor | float
) -> torch.Tensor:
    """The TacEx exploration bonus of eq. (4), lambda times the weighted disagreement.

    Args:
        sigmas: Modality name -> ||sigma^k||, shape (batch,).
        weights: The modality weights omega.
        lam: The information-gain temperature lambda.
    """
    return lam * weighted_disagreement(sigmas, weights)
