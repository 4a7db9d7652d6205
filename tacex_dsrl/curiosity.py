"""The curiosity component: ensemble dynamics, its feature space, and the information gain.

`Curiosity` is what a learner's update calls for the TacEx bonus. It owns:

* the feature space the ensemble reads and predicts: a frozen, randomly
  initialised encoder (`FrozenFeatures`, default; stationary targets, as the
  authors' explorer; the learner's own encoder when that one is frozen too)
  or the critic-trained encoder's features (detached);
* cumulative standardization of the ensemble's inputs and targets
  (`RunningStats`), and of the weighted information gain itself;
* the ensemble (`EnsembleDynamics`) and its optimizer;
* lambda, the information-gain temperature of eq. (4), and its optimizer.

It exposes values (``bonus``) and steps (``dynamics_step``, ``lambda_step``);
nothing is carried from one call to the next except these statistics and
parameters.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from tacex_dsrl import losses
from tacex_dsrl.bonus import tacex_bonus
from tacex_dsrl.config import DynamicsConfig
from tacex_dsrl.ensemble import EnsembleDynamics, RunningStats
from tacex_dsrl.networks import FrozenFeatures, adam
from tacex_dsrl.types import Observation, ObservationSpec
from tacex_dsrl.weights import ModalityWeights

Features = dict[str, torch.Tensor]


def summed_taxels(tactile: torch.Tensor) -> torch.Tensor:
    """log(1 + summed normal force) of a (B, H, W, 3) map (channel 0 is normal), shape (B,)."""
    total = tactile[..., 0].clamp_min(0).flatten(1).sum(-1)
    return torch.log1p(total)


class Curiosity(nn.Module):
    """Ensemble dynamics over a feature space, with the standardized information gain and lambda.

    Args:
        spec: Observation modalities and shapes.
        critic_dims: Modality -> size of the critic encoder's features (used
            when ``cfg.targets == "critic"``).
        action_dim: Size of the action.
        weights: Modality weights omega.
        cfg: Ensemble sizes, bonus mode, aggregation, feature space, floors.
        tactile_target: ``"features"`` predicts the next tactile feature;
            ``"summed"`` predicts log(1 + summed normal force), one number
            (the paper's summed-taxel disagreement control).
        frozen_dim: Feature size of its own frozen encoder.
        encoder_frozen: The learner's encoder is itself a frozen random
            encoder, so frozen targets reuse its features instead of a second one.
    """

    def __init__(
        self,
        spec: ObservationSpec,
        critic_dims: dict[str, int],
        action_dim: int,
        weights: ModalityWeights,
        cfg: DynamicsConfig,
        tactile_target: str = "features",
        frozen_dim: int = 64,
        encoder_frozen: bool = False,
    ) -> None:
        super().__init__()
        if tactile_target not in ("features", "summed"):
            raise ValueError(f"tactile_target {tactile_target!r} is not one of features, summed")
        if tactile_target == "summed" and spec.tactile_shape is None:
            raise ValueError("the summed-taxel disagreement needs tactile observations; add a tactile map to the spec")
        self.cfg, self.weights, self.tactile_target = cfg, weights, tactile_target
        own = cfg.targets == "frozen" and not encoder_frozen
        self.frozen = FrozenFeatures(spec, frozen_dim) if own else None
        in_dims = self.frozen.dims if self.frozen is not None else dict(critic_dims)
        target_dims = dict(in_dims)
        if tactile_target == "summed":
            target_dims["tactile"] = 1
        self.dynamics = EnsembleDynamics(sum(in_dims.values()), action_dim, target_dims, cfg)
        self.input_stats = RunningStats(sum(in_dims.values()), cfg.std_floor)
        self.gain_stats = RunningStats(1, 1e-6)
        self.log_lambda = nn.Parameter(torch.tensor(math.log(cfg.init_lambda)))
        self.dynamics_opt = adam(self.dynamics.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.lambda_opt = adam([self.log_lambda], lr=cfg.lambda_lr)

    @property
    def lam(self) -> torch.Tensor:
        """lambda (1 in the intrinsic mode, which has no temperature)."""
        return self.log_lambda.exp() if self.cfg.bonus == "maxinfo" else self.log_lambda.new_ones(())

    @torch.no_grad()
    def features(self, obs: Observation, critic_feats: Features) -> Features:
        """The ensemble's features of ``obs``: its frozen encoder's, or the learner encoder's (detached)."""
        if self.frozen is not None:
            return self.frozen(obs)
        return {k: v.detach() for k, v in critic_feats.items()}

    def _inputs(self, feats: Features) -> torch.Tensor:
        return self.input_stats.normalize(torch.cat(list(feats.values()), dim=-1))

    def bonus(
        self, feats: Features, actions: torch.Tensor, lam: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """lambda * z(weighted information gain) at (features, actions), differentiable in ``actions``.

        Args:
            feats: The ensemble's features of s (see ``features``).
            actions: Actions (B, action_dim).
            lam: lambda; default 1 (callers pass ``self.lam`` where eq. (4) applies).

        Returns:
            (bonus (B,), per-modality I^k and the raw weighted gain under ``"gain"``).
        """
        return self.bonus_of(self.predict(feats, actions), lam)

    def predict(self, feats: Features, actions: torch.Tensor) -> dict[str, torch.Tensor]:
        """The members' standardized predictions at (features, actions): modality -> (E, B, d)."""
        return self.dynamics(self._inputs(feats), actions)

    def bonus_of(
        self, preds: dict[str, torch.Tensor], lam: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """`bonus` from member predictions already made (see ``predict``)."""
        return tacex_bonus(
            preds,
            self.weights,
            1.0 if lam is None else lam,
            self.cfg.aggregation,
            self.cfg.aleatoric_std,
            self.gain_stats.mean.float(),
            self.gain_stats.std,
        )

    def observe(self, feats: Features, actions: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Folds a batch into the input and gain statistics.

        Returns:
            (the batch's z-scored gain (B,), detached; the members' predictions at the batch, modality ->
            (E, B, d), with their graph: ``dynamics_step`` trains on them instead of predicting again, which
            gives the same numbers as long as neither the statistics nor the ensemble change in between).
        """
        with torch.no_grad():
            self.input_stats.update(torch.cat(list(feats.values()), dim=-1))
        preds = self.predict(feats, actions)
        with torch.no_grad():
            _, parts = self.bonus_of({k: v.detach() for k, v in preds.items()})
            self.gain_stats.update(parts["gain"][:, None])
            z = (parts["gain"] - self.gain_stats.mean.float()) / self.gain_stats.std
        return z, preds

    def targets(self, next_feats: Features, next_obs: Observation) -> Features:
        """Modality -> next-state prediction target (B, d)."""
        if self.tactile_target == "summed":
            return {**next_feats, "tactile": summed_taxels(next_obs.require("tactile"))[:, None]}
        return next_feats

    def dynamics_step(
        self,
        feats: Features,
        actions: torch.Tensor,
        next_targets: Features,
        rewards: torch.Tensor,
        preds: dict[str, torch.Tensor] | None = None,
    ) -> dict[str, float]:
        """One AdamW step of the ensemble on standardized targets (each member sees the same batch).

        Args:
            feats: The ensemble's features of s.
            actions: Actions (B, action_dim).
            next_targets: Modality -> next-state target (``targets``).
            rewards: Rewards (B,).
            preds: The members' predictions at (feats, actions) with their graph, as ``observe`` returned
                them since the last ensemble step; None predicts them here.
        """
        raw = self.dynamics.targets(next_targets, rewards)
        self.dynamics.normalizer.update(raw)
        targets = self.dynamics.split(self.dynamics.normalizer.normalize(raw))
        loss, info = losses.dynamics_loss(self.predict(feats, actions) if preds is None else preds, targets)
        self.dynamics_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.dynamics_opt.step()
        return info

    def lambda_step(self, gain: torch.Tensor, target_gain: torch.Tensor) -> dict[str, float]:
        """MaxInfoRL's lambda update on two gains standardized by the same statistics."""
        loss, info = losses.info_gain_temperature_loss(self.log_lambda, gain.mean(), target_gain.mean())
        self.lambda_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.lambda_opt.step()
        return info

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        """Name -> optimizer, for checkpoints."""
        return {"dynamics_opt": self.dynamics_opt, "lambda_opt": self.lambda_opt}
