"""Per-modality epistemic disagreement, the information gain, and the TacEx bonus of eq. (4).

bonus(s, a) = lambda * z(omega_v I^v + omega_iota I^iota + omega_z I^z)

sigma^k is the standard deviation across ensemble members of the predicted
next-state features of modality k (member axis first, standardized targets).
I^k aggregates it over the modality's dimensions, either as eq. (4)'s
Euclidean norm ||sigma^k|| (``"norm"``) or as the authors' code does, the mean
over dimensions of log(1 + (sigma_d / sigma_al)^2) (``"log_ratio"``). z(.)
standardizes the weighted gain by the run's cumulative mean and std of it, so
that the bonus is commensurate with rewards and entropy whatever the units.
`tacex_bonus` is the one function every learner calls.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

from tacex_dsrl.weights import MODALITIES, ModalityWeights

AGGREGATIONS = ("log_ratio", "norm")


def member_std(pred: torch.Tensor) -> torch.Tensor:
    """Disagreement sigma across members.

    Args:
        pred: Predictions, shape (members, batch, dim).

    Returns:
        Population standard deviation over members, shape (batch, dim).
    """
    # Two passes over the member axis: torch's std(dim=0) reduces over the outer axis about 20x slower on a CPU.
    dev = pred - pred.mean(dim=0)
    return dev.square().mean(dim=0).sqrt()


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


def modality_information_gain(
    preds: Mapping[str, torch.Tensor], aggregation: str = "log_ratio", aleatoric_std: float = 1e-3
) -> dict[str, torch.Tensor]:
    """I^k for each modality k in ``preds``, aggregated over its dimensions.

    Args:
        preds: Modality name -> member predictions (members, batch, dim).
        aggregation: ``"log_ratio"``: mean over dimensions of
            log(1 + (sigma_d / aleatoric_std)^2); ``"norm"``: ||sigma^k||.
        aleatoric_std: sigma_al of the log-ratio.

    Returns:
        Modality name -> I^k, shape (batch,).

    Raises:
        ValueError: On an unknown aggregation.
    """
    if aggregation == "norm":
        return modality_disagreement(preds)
    if aggregation != "log_ratio":
        raise ValueError(f"unknown aggregation {aggregation!r}; accepted: {', '.join(AGGREGATIONS)}")
    return {k: torch.log1p((member_std(p) / aleatoric_std) ** 2).mean(dim=-1) for k, p in preds.items()}


def tacex_bonus(
    preds: Mapping[str, torch.Tensor],
    weights: ModalityWeights,
    lam: torch.Tensor | float = 1.0,
    aggregation: str = "log_ratio",
    aleatoric_std: float = 1e-3,
    gain_mean: torch.Tensor | float = 0.0,
    gain_std: torch.Tensor | float = 1.0,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The TacEx bonus: lambda times the standardized, modality-weighted information gain.

    With ``gain_mean=0, gain_std=1`` and ``aggregation="norm"`` this is eq. (4)
    exactly. The reward-free explorer uses it with ``lam=1`` as its reward.

    Args:
        preds: Modality name -> member predictions (members, batch, dim); a
            ``reward`` entry is ignored.
        weights: The modality weights omega.
        lam: The information-gain temperature lambda.
        aggregation: How sigma is aggregated per modality (`modality_information_gain`).
        aleatoric_std: sigma_al of the log-ratio.
        gain_mean: Mean of the weighted gain subtracted before scaling.
        gain_std: Standard deviation the weighted gain is divided by.

    Returns:
        (bonus (batch,), the unweighted I^k per modality, the raw weighted gain under ``"gain"``).
    """
    per_modality = modality_information_gain(
        {k: v for k, v in preds.items() if k != "reward"}, aggregation, aleatoric_std
    )
    gain = weighted_disagreement(per_modality, weights)
    return lam * (gain - gain_mean) / gain_std, {**per_modality, "gain": gain}
