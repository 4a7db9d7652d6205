"""Losses as pure functions of tensors: (inputs, cfg values) -> (loss, info).

The learners call them in order and step the optimizers; ``info`` holds
detached scalars under namespaced keys for logging.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

Info = dict[str, float]


def soft_td_target(
    next_q: torch.Tensor,
    next_log_prob: torch.Tensor,
    rewards: torch.Tensor,
    discounts: torch.Tensor,
    dones: torch.Tensor,
    alpha: torch.Tensor,
    next_bonus: torch.Tensor | None = None,
    backup_entropy: bool = True,
) -> torch.Tensor:
    """r + gamma^k (1 - done) (min Q'(s', a') - alpha log pi(a'|s') + bonus(s', a')).

    Args:
        next_q: min of the target critics at (s', a'), (B,).
        next_log_prob: log pi(a'|s'), (B,).
        rewards: Transition rewards, (B,).
        discounts: gamma**k per transition, (B,).
        dones: Terminal flags, (B,).
        alpha: Entropy temperature.
        next_bonus: MaxInfoSAC: lambda * weighted disagreement at (s', a'), (B,).
        backup_entropy: Include the entropy/bonus terms in the target.
    """
    v = next_q
    if backup_entropy:
        v = v - alpha * next_log_prob
        if next_bonus is not None:
            v = v + next_bonus
    return (rewards + discounts * (1.0 - dones) * v).detach()


def critic_loss(q1: torch.Tensor, q2: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, Info]:
    """Squared TD error of both critics against a fixed target.

    Args:
        q1: First critic at (s, a), (B,).
        q2: Second critic at (s, a), (B,).
        target: TD target, (B,).
    """
    loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
    return loss, {"losses/critic": loss.item(), "critic/q1": q1.mean().item(), "critic/target": target.mean().item()}


def actor_loss(
    q: torch.Tensor, log_prob: torch.Tensor, alpha: torch.Tensor, bonus: torch.Tensor | None = None
) -> tuple[torch.Tensor, Info]:
    """-(Q(s, pi(s)) - alpha log pi + bonus(s, pi(s))), averaged.

    Args:
        q: min critic at the actor's actions, (B,).
        log_prob: log-probabilities of those actions, (B,).
        alpha: Entropy temperature (treated as a constant).
        bonus: MaxInfoSAC: lambda * weighted disagreement at the actor's actions, (B,).
    """
    objective = q - alpha.detach() * log_prob
    if bonus is not None:
        objective = objective + bonus
    loss = -objective.mean()
    return loss, {"losses/actor": loss.item(), "actor/entropy": -log_prob.mean().item()}


def temperature_loss(
    log_alpha: torch.Tensor, entropy: torch.Tensor, target_entropy: float
) -> tuple[torch.Tensor, Info]:
    """alpha (H - H_target): alpha falls while the entropy exceeds its target.

    Args:
        log_alpha: The learnable log-temperature (scalar).
        entropy: Mean policy entropy -E[log pi] (treated as a constant).
        target_entropy: The entropy target.
    """
    alpha = log_alpha.exp()
    loss = alpha * (entropy.detach() - target_entropy)
    return loss, {"losses/temperature": loss.item(), "temperature/alpha": alpha.item()}


def info_gain_temperature_loss(
    log_lambda: torch.Tensor, info_gain: torch.Tensor, target_info_gain: torch.Tensor
) -> tuple[torch.Tensor, Info]:
    """lambda (I - I_target), MaxInfoRL's automatic tuning of lambda.

    The target is the information gain of the slowly moving target actor, so
    lambda grows while the current policy gains less information than it.

    Args:
        log_lambda: The learnable log of lambda (scalar).
        info_gain: Mean weighted disagreement at the actor's actions (constant).
        target_info_gain: The same at the target actor's actions (constant).
    """
    lam = log_lambda.exp()
    loss = lam * (info_gain.detach() - target_info_gain.detach())
    return loss, {"losses/lambda": loss.item(), "bonus/lambda": lam.item()}


def dynamics_loss(preds: dict[str, torch.Tensor], targets: dict[str, torch.Tensor]) -> tuple[torch.Tensor, Info]:
    """Squared error of every member against the standardized targets, weighted per modality.

    Each modality's block contributes the mean over its own dimensions, so a
    64-dimensional feature block and a one-dimensional reward carry the same
    weight and no modality swamps the gradients of the shared trunk.

    Args:
        preds: Modality name -> standardized member predictions (E, B, d).
        targets: Modality name -> standardized targets (B, d), shared by all members.
    """
    per_block = {k: ((p - targets[k].unsqueeze(0)) ** 2).mean(dim=(1, 2)) for k, p in preds.items()}  # (E,) each
    loss = torch.stack(list(per_block.values())).sum(0).sum()
    members = next(iter(preds.values())).shape[0]
    info = {"losses/dynamics": loss.item() / members}
    info.update({f"dynamics/{k}": v.mean().item() for k, v in per_block.items()})
    return loss, info


def expectile_loss(diff: torch.Tensor, expectile: float) -> tuple[torch.Tensor, Info]:
    """IQL's value loss: mean |tau - 1(diff < 0)| diff^2, with diff = Q(s, a) - V(s) on data actions.

    Above 0.5 the loss weighs under-estimates more, so V approaches an upper
    expectile of Q over the data's actions: a max over in-distribution actions
    that never queries Q at an action the buffer lacks.

    Args:
        diff: Q(s, a) - V(s), (B,); Q is treated as a constant.
        expectile: tau in (0, 1) (0.5: the mean, the SARSA value).
    """
    weight = torch.where(diff < 0, 1.0 - expectile, expectile)
    loss = (weight * diff**2).mean()
    return loss, {"losses/value": loss.item(), "value/advantage": diff.mean().item()}


def advantage_weighted_loss(
    log_prob: torch.Tensor, advantage: torch.Tensor, temperature: float, max_weight: float
) -> tuple[torch.Tensor, Info]:
    """IQL's actor loss: -mean(exp(beta A) log pi(a|s)) over data actions, the weights clipped at ``max_weight``.

    Args:
        log_prob: log pi(a|s) of the data actions, (B,).
        advantage: Q(s, a) - V(s), (B,) (a constant).
        temperature: beta; 0 is behaviour cloning.
        max_weight: Upper bound of the weights (IQL: 100).
    """
    weight = torch.exp(temperature * advantage.detach()).clamp(max=max_weight)
    loss = -(weight * log_prob).mean()
    return loss, {"losses/actor": loss.item(), "actor/weight": weight.mean().item()}
