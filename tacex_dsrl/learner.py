"""SAC and MaxInfoSAC learners over encoded observations.

The critic trains the encoder; the actor reads detached features (DrQ-v2's
split, which also lets the next-state features be computed once per update
and reused as the dynamics model's targets). MaxInfoSAC adds an ensemble
dynamics model whose weighted per-modality disagreement, scaled by an
auto-tuned lambda, enters both the critic target and the actor objective.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from pathlib import Path

import torch
from torch import nn

from tacex_dsrl import losses
from tacex_dsrl.bonus import modality_disagreement, weighted_disagreement
from tacex_dsrl.checkpoint import load_tensors, optimizer_from_flat, optimizer_to_flat, save_tensors
from tacex_dsrl.config import LearnerConfig, from_dict, to_dict
from tacex_dsrl.ensemble import EnsembleDynamics
from tacex_dsrl.networks import Actor, DoubleCritic, Encoder, concat_features
from tacex_dsrl.types import Batch, Observation, ObservationSpec
from tacex_dsrl.weights import ModalityWeights


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target <- (1 - tau) target + tau source, parameter by parameter."""
    torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)


class SACLearner(nn.Module):
    """Soft actor-critic with automatic temperature.

    Args:
        spec: Observation modalities and shapes.
        action_dim: Size of the action (DSRL: the noise w).
        cfg: Learner configuration (paper defaults).
        device: Torch device for all networks.
    """

    kind = "sac"

    def __init__(self, spec: ObservationSpec, action_dim: int, cfg: LearnerConfig = LearnerConfig(), device: str | torch.device = "cpu") -> None:
        super().__init__()
        self.spec, self.action_dim, self.cfg = spec, action_dim, cfg
        sac = cfg.sac
        self.encoder = Encoder(spec, cfg.encoder)
        d = self.encoder.out_dim
        self.actor = Actor(d, action_dim, sac)
        self.critic = DoubleCritic(d, action_dim, sac.hidden)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(sac.init_temperature)))
        self.target_entropy = float(-action_dim if sac.target_entropy is None else sac.target_entropy)
        self.to(device)
        self.device = torch.device(device)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=sac.actor_lr)
        self.critic_opt = torch.optim.Adam([*self.critic.parameters(), *self.encoder.parameters()], lr=sac.critic_lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=sac.temperature_lr)
        self.num_updates = 0

    @property
    def alpha(self) -> torch.Tensor:
        """The entropy temperature alpha."""
        return self.log_alpha.exp()

    @torch.no_grad()
    def act(self, obs: Observation, deterministic: bool = False) -> torch.Tensor:
        """Actions (B, action_dim) for a batch of observations."""
        s = concat_features(self.encoder(obs.to(self.device)))
        return self.actor(s, deterministic=deterministic)[0]

    def next_bonus(self, s2: torch.Tensor, a2: torch.Tensor) -> torch.Tensor | None:
        """The exploration bonus at (s', a') for the critic target; SAC has none."""
        return None

    def actor_bonus(self, s: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor | None, dict]:
        """The exploration bonus at the actor's actions; SAC has none."""
        return None, {}

    def update(self, batch: Batch) -> dict[str, float]:
        """One gradient step of critic (+encoder), actor and temperature.

        Args:
            batch: Transitions on this learner's device.

        Returns:
            Logging info with namespaced keys.
        """
        feats = self.encoder(batch.obs)
        s = concat_features(feats)
        with torch.no_grad():
            next_feats = self.encoder(batch.next_obs)
            s2 = concat_features(next_feats)
            a2, logp2 = self.actor(s2)
            nq = torch.min(*self.target_critic(s2, a2))
            target = losses.soft_td_target(nq, logp2, batch.rewards, batch.discounts, batch.dones, self.alpha,
                                           self.next_bonus(s2, a2), self.cfg.sac.backup_entropy)
        c_loss, info = losses.critic_loss(*self.critic(s, batch.actions), target)
        self.critic_opt.zero_grad(set_to_none=True)
        c_loss.backward()
        self.critic_opt.step()

        sd = s.detach()
        a, logp = self.actor(sd)
        q = torch.min(*self.critic(sd, a))
        bonus, bonus_info = self.actor_bonus(sd, a)
        a_loss, a_info = losses.actor_loss(q, logp, self.alpha, bonus)
        self.actor_opt.zero_grad(set_to_none=True)
        a_loss.backward(inputs=list(self.actor.parameters()))
        self.actor_opt.step()

        t_loss, t_info = losses.temperature_loss(self.log_alpha, -logp.detach().mean(), self.target_entropy)
        self.alpha_opt.zero_grad(set_to_none=True)
        t_loss.backward()
        self.alpha_opt.step()

        info.update(a_info, **t_info, **bonus_info)
        info.update(self.extra_updates(batch, sd, next_feats))
        soft_update(self.target_critic, self.critic, self.cfg.sac.tau)
        self.num_updates += 1
        return info

    def extra_updates(self, batch: Batch, s: torch.Tensor, next_feats: dict[str, torch.Tensor]) -> dict[str, float]:
        """Hook for subclasses (lambda and dynamics steps); SAC has none."""
        return {}

    # -- checkpoints -----------------------------------------------------------------------------
    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        """Name -> optimizer, for checkpoints."""
        return {"actor_opt": self.actor_opt, "critic_opt": self.critic_opt, "alpha_opt": self.alpha_opt}

    def describe(self) -> dict:
        """JSON description: which learner, spec, action size, config."""
        return {"kind": self.kind, "spec": dataclasses.asdict(self.spec), "action_dim": self.action_dim,
                "config": to_dict(self.cfg), "num_updates": self.num_updates}

    def save(self, path: str | Path) -> None:
        """Saves networks, optimizers and alpha/lambda atomically to one safetensors file."""
        tensors = {f"model/{k}": v for k, v in self.state_dict().items()}
        opt_desc = {}
        for name, opt in self.optimizers().items():
            t, d = optimizer_to_flat(f"opt/{name}", opt)
            tensors.update(t)
            opt_desc[name] = d
        save_tensors(path, tensors, {"learner": self.describe(), "optimizers": opt_desc})

    def load(self, path: str | Path) -> None:
        """Restores what ``save`` wrote, refusing a file from another configuration.

        Raises:
            ValueError: If the file was saved by a different learner or config.
        """
        tensors, meta = load_tensors(path)
        theirs, ours = meta.get("learner", {}), self.describe()
        for key in sorted(set(ours) - {"num_updates"}):
            if json.dumps(theirs.get(key), sort_keys=True) != json.dumps(ours[key], sort_keys=True):
                raise ValueError(f"checkpoint {path} has a different {key} than this learner "
                                 f"({theirs.get(key)!r} vs {ours[key]!r}); load it into a learner built with the same settings")
        self.load_state_dict({k[len("model/"):]: v for k, v in tensors.items() if k.startswith("model/")})
        for name, opt in self.optimizers().items():
            optimizer_from_flat(f"opt/{name}", opt, tensors, meta["optimizers"][name])
        self.num_updates = int(theirs.get("num_updates", 0))


class MaxInfoSACLearner(SACLearner):
    """MaxInfoSAC with the TacEx modality-weighted bonus of eq. (4).

    Args:
        spec: Observation modalities and shapes.
        action_dim: Size of the action.
        weights: Modality weights omega (each weighted modality must be in ``spec``).
        cfg: Learner configuration.
        device: Torch device.
    """

    kind = "maxinfosac"

    def __init__(self, spec: ObservationSpec, action_dim: int, weights: ModalityWeights, cfg: LearnerConfig = LearnerConfig(), device: str | torch.device = "cpu") -> None:
        super().__init__(spec, action_dim, cfg, device)
        self.weights = weights
        dims = self.encoder.dims
        missing = [m for m in ("visual", "tactile", "latent") if getattr(weights, m) > 0 and m not in dims]
        if missing:
            raise ValueError(f"--weights {weights} weight the {', '.join(missing)} modality, which this learner "
                             f"does not observe; observed modalities: {sorted(dims)}")
        dyn = cfg.dynamics
        self.dynamics = EnsembleDynamics(self.encoder.out_dim, action_dim, self.target_dims(), dyn).to(device)
        self.bonus_enabled = True  # explore-then-exploit switches the bonus off
        self.target_actor = copy.deepcopy(self.actor).requires_grad_(False)
        self.log_lambda = nn.Parameter(torch.tensor(math.log(dyn.init_lambda), device=device))
        self.lambda_opt = torch.optim.Adam([self.log_lambda], lr=dyn.lambda_lr)
        self.dynamics_opt = torch.optim.AdamW(self.dynamics.parameters(), lr=dyn.lr, weight_decay=dyn.weight_decay)
        self._last_info_gain: tuple[torch.Tensor, torch.Tensor] | None = None
        self.register_buffer("bonus_scale", torch.ones((), device=device))
        self.register_buffer("bonus_scale_count", torch.zeros((), dtype=torch.long, device=device))

    @property
    def lam(self) -> torch.Tensor:
        """The information-gain temperature lambda."""
        return self.log_lambda.exp()

    def disagreement(self, s: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Weighted disagreement (B,) and each modality's ||sigma^k|| at (s, a).

        The weighted sum is divided by its running batch mean (``bonus_scale``),
        as MaxInfoRL normalizes its information gain: disagreement shrinks by
        orders of magnitude as the model learns, and the division keeps the
        bonus commensurate with rewards and entropy, so novel (s, a) stand
        out as values above 1. The constant factor per step leaves eq. (4)'s
        ranking of actions unchanged.
        """
        sigmas = modality_disagreement(self.dynamics(s, a))
        return weighted_disagreement(sigmas, self.weights) / self.bonus_scale.clamp_min(1e-8), sigmas

    def target_dims(self) -> dict[str, int]:
        """Modality -> size of the dynamics model's next-state prediction target."""
        return dict(self.encoder.dims)

    def prediction_targets(self, batch: Batch, next_feats: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Modality -> next-state target (B, dim): the encoded next observation."""
        return next_feats

    def next_bonus(self, s2: torch.Tensor, a2: torch.Tensor) -> torch.Tensor | None:
        if not self.bonus_enabled:
            return None
        return self.lam.detach() * self.disagreement(s2, a2)[0]

    def actor_bonus(self, s: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor | None, dict]:
        if not self.bonus_enabled:
            self._last_info_gain = None
            return None, {}
        gain, sigmas = self.disagreement(s, a)
        self._update_bonus_scale(weighted_disagreement(sigmas, self.weights).detach().mean())
        with torch.no_grad():
            ta, _ = self.target_actor(s)
            target_gain = self.disagreement(s, ta)[0]
        self._last_info_gain = (gain.detach().mean(), target_gain.mean())
        info = {f"bonus/{k}": v.detach().mean().item() for k, v in sigmas.items()}
        info["bonus/info_gain"] = self._last_info_gain[0].item()
        return self.lam.detach() * gain, info

    @torch.no_grad()
    def _update_bonus_scale(self, batch_mean: torch.Tensor) -> None:
        m = self.cfg.dynamics.normalizer_momentum if self.bonus_scale_count > 0 else 1.0
        self.bonus_scale.lerp_(batch_mean, m)
        self.bonus_scale_count += 1

    def extra_updates(self, batch: Batch, s: torch.Tensor, next_feats: dict[str, torch.Tensor]) -> dict[str, float]:
        info: dict[str, float] = {}
        if self._last_info_gain is not None:
            gain, target_gain = self._last_info_gain
            l_loss, info = losses.info_gain_temperature_loss(self.log_lambda, gain, target_gain)
            self.lambda_opt.zero_grad(set_to_none=True)
            l_loss.backward()
            self.lambda_opt.step()

        targets = self.dynamics.targets(self.prediction_targets(batch, next_feats), batch.rewards)
        self.dynamics.normalizer.update(targets)
        preds = torch.cat(list(self.dynamics(s, batch.actions).values()), dim=-1)
        d_loss, d_info = losses.dynamics_loss(preds, self.dynamics.normalizer.normalize(targets))
        self.dynamics_opt.zero_grad(set_to_none=True)
        d_loss.backward()
        self.dynamics_opt.step()
        soft_update(self.target_actor, self.actor, self.cfg.sac.tau)
        info.update(d_info)
        return info

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {**super().optimizers(), "lambda_opt": self.lambda_opt, "dynamics_opt": self.dynamics_opt}

    def describe(self) -> dict:
        return {**super().describe(), "weights": str(self.weights)}


class SummedTaxelMaxInfoSACLearner(MaxInfoSACLearner):
    """MaxInfoSAC whose tactile prediction target is the summed taxel signal.

    The ensemble predicts symlog(sum of the next map's normal forces), one
    number instead of the spatial tactile features, so its disagreement
    carries no contact-location information: the paper's summed-taxel
    disagreement control.
    """

    kind = "summed_taxel_maxinfosac"

    def target_dims(self) -> dict[str, int]:
        if self.spec.tactile_shape is None:
            raise ValueError("the summed-taxel disagreement needs tactile observations; add a tactile map to the spec")
        return {**self.encoder.dims, "tactile": 1}

    def prediction_targets(self, batch: Batch, next_feats: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {**next_feats, "tactile": summed_taxels(batch.next_obs.tactile)[:, None]}


def summed_taxels(tactile: torch.Tensor) -> torch.Tensor:
    """symlog of the summed normal force of a (B, H, W, 3) map (channel 0 is normal), shape (B,)."""
    total = tactile[..., 0].clamp_min(0).flatten(1).sum(-1)
    return torch.log1p(total)


LEARNERS = {cls.kind: cls for cls in (SACLearner, MaxInfoSACLearner, SummedTaxelMaxInfoSACLearner)}


def load_learner(path: str | Path, device: str | torch.device = "cpu") -> SACLearner:
    """Builds the learner a checkpoint describes and loads it.

    Args:
        path: A file written by ``SACLearner.save``.
        device: Torch device.
    """
    from tacex_dsrl.weights import parse_weights

    _, meta = load_tensors(path)
    desc = meta["learner"]
    spec = ObservationSpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in desc["spec"].items()})
    cfg = from_dict(LearnerConfig, desc["config"])
    if desc["kind"] == "drq":  # drq.py imports this module, so it registers lazily
        from tacex_dsrl.drq import DrQLearner

        LEARNERS.setdefault("drq", DrQLearner)
    if desc["kind"] not in LEARNERS:
        raise ValueError(f"checkpoint {path} holds an unknown learner kind {desc['kind']!r}; known: {sorted(LEARNERS)}")
    cls = LEARNERS[desc["kind"]]
    if "weights" in desc:
        learner = cls(spec, desc["action_dim"], parse_weights(desc["weights"]), cfg, device)
    else:
        learner = cls(spec, desc["action_dim"], cfg, device)
    learner.load(path)
    return learner
