"""SAC, MaxInfoSAC, DrQ and (offline) IQL learners over encoded observations.

The critic trains the encoder; the actor reads detached features (DrQ-v2's
split). MaxInfoSAC adds a `Curiosity` component (ensemble dynamics over a
frozen feature space, the standardized modality-weighted information gain,
lambda). In the ``"maxinfo"`` mode (eq. 4) lambda times the gain enters both
the critic target and the actor objective; in the ``"intrinsic"`` mode (the
authors' reward-free explorer) the gain is the reward. One ``update`` serves
every learner; what differs is whether it has a curiosity component.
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
from tacex_dsrl.checkpoint import load_tensors, optimizer_from_flat, optimizer_to_flat, save_tensors
from tacex_dsrl.config import IQLConfig, LearnerConfig, from_dict, to_dict
from tacex_dsrl.curiosity import Curiosity, summed_taxels  # noqa: F401  (summed_taxels is public here too)
from tacex_dsrl.drq import shift_batch
from tacex_dsrl.errors import UserError
from tacex_dsrl.networks import Actor, DoubleCritic, Encoder, adam, concat_features, mlp, with_step_kernel
from tacex_dsrl.types import Batch, Observation, ObservationSpec
from tacex_dsrl.weights import ModalityWeights, parse_weights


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
    target_actor: Actor  # set (by MaxInfoSACLearner) exactly when ``curiosity`` is

    def __init__(
        self,
        spec: ObservationSpec,
        action_dim: int,
        cfg: LearnerConfig = LearnerConfig(),
        device: str | torch.device = "cpu",
    ) -> None:
        super().__init__()
        self.spec, self.action_dim, self.cfg = spec, action_dim, cfg
        sac = cfg.sac
        self.curiosity: Curiosity | None = None  # MaxInfoSAC's bonus component
        self.encoder = Encoder(spec, cfg.encoder)
        d = self.encoder.out_dim
        self.actor = Actor(d, action_dim, sac)
        self.critic = DoubleCritic(d, action_dim, sac.hidden)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(sac.init_temperature)))
        self.target_entropy = float(-action_dim if sac.target_entropy is None else sac.target_entropy)
        self.to(device)
        self.device = torch.device(device)
        self.actor_opt = adam(self.actor.parameters(), lr=sac.actor_lr)
        self.critic_opt = adam([*self.critic.parameters(), *self.encoder.parameters()], lr=sac.critic_lr)
        self.alpha_opt = adam([self.log_alpha], lr=sac.temperature_lr)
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

    def augment(self, batch: Batch) -> Batch:
        """The batch the update trains on (DrQ shifts its images); unchanged here."""
        return batch

    def update(self, batch: Batch, bonus: bool = True) -> dict[str, float]:
        """One gradient step of critic (+encoder), actor, temperature and, with curiosity, lambda and dynamics.

        Args:
            batch: Transitions on this learner's device.
            bonus: Use the exploration bonus in this step (explore-then-exploit
                turns it off after exploring); the dynamics model trains either way.

        Returns:
            Logging info with namespaced keys.
        """
        batch = self.augment(batch)
        cur = self.curiosity
        feats = self.encoder(batch.obs)
        s = concat_features(feats)
        info: dict[str, float] = {}
        with torch.no_grad():
            next_feats = self.encoder(batch.next_obs)
            s2 = concat_features(next_feats)
            a2, logp2 = self.actor(s2)
            nq = torch.min(*self.target_critic(s2, a2))
        rewards, next_bonus, preds = batch.rewards, None, None
        if cur is not None:
            cf, cf2 = cur.features(batch.obs, feats), cur.features(batch.next_obs, next_feats)
            z, preds = cur.observe(cf, batch.actions)  # preds keep their graph: the dynamics step trains on them
            info["bonus/gain_z_spread"] = z.std().item()
            if bonus and cur.cfg.bonus == "intrinsic":
                rewards = rewards + z
                info["bonus/intrinsic_reward"] = z.mean().item()
            elif bonus:
                with torch.no_grad():
                    next_bonus = cur.bonus(cf2, a2, cur.lam.detach())[0]
        with torch.no_grad():
            target = losses.soft_td_target(
                nq, logp2, rewards, batch.discounts, batch.dones, self.alpha, next_bonus, self.cfg.sac.backup_entropy
            )
        q1, q2 = self.critic(s, batch.actions)
        c_loss, c_info = losses.critic_loss(q1, q2, target)
        self.critic_opt.zero_grad(set_to_none=True)
        c_loss.backward()
        self.critic_opt.step()

        sd = s.detach()
        a, logp = self.actor(sd)
        q = torch.min(*self.critic(sd, a))
        gain = None
        if cur is not None and bonus and cur.cfg.bonus == "maxinfo":
            gain, parts = cur.bonus(cf, a)
            info.update({f"bonus/{k}": v.detach().mean().item() for k, v in parts.items()})
        a_loss, a_info = losses.actor_loss(
            q, logp, self.alpha, None if gain is None or cur is None else cur.lam.detach() * gain
        )
        t_loss, t_info = losses.temperature_loss(self.log_alpha, -logp.detach().mean(), self.target_entropy)
        self.actor_opt.zero_grad(set_to_none=True)
        self.alpha_opt.zero_grad(set_to_none=True)
        # One backward pass serves both: the actor loss reads alpha detached, the temperature loss no actor weight.
        (a_loss + t_loss).backward(inputs=[*self.actor.parameters(), self.log_alpha])
        self.actor_opt.step()
        self.alpha_opt.step()
        info.update(c_info, **a_info, **t_info)

        if cur is not None:
            if gain is not None:
                with torch.no_grad():
                    target_gain = cur.bonus(cf, self.target_actor(sd)[0])[0]
                info.update(cur.lambda_step(gain.detach(), target_gain))
            next_targets = cur.targets(cf2, batch.next_obs)
            info.update(cur.dynamics_step(cf, batch.actions, next_targets, batch.rewards, preds))
            soft_update(self.target_actor, self.actor, self.cfg.sac.tau)
        soft_update(self.target_critic, self.critic, self.cfg.sac.tau)
        self.num_updates += 1
        return info

    # -- checkpoints -----------------------------------------------------------------------------
    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        """Name -> optimizer, for checkpoints."""
        opts = {"actor_opt": self.actor_opt, "critic_opt": self.critic_opt, "alpha_opt": self.alpha_opt}
        return {**opts, **(self.curiosity.optimizers() if self.curiosity is not None else {})}

    def describe(self) -> dict:
        """JSON description: which learner, spec, action size, config."""
        return {
            "kind": self.kind,
            "spec": dataclasses.asdict(self.spec),
            "action_dim": self.action_dim,
            "config": to_dict(self.cfg),
            "num_updates": self.num_updates,
        }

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
        theirs, ours = dict(meta.get("learner", {})), self.describe()
        try:  # a config field added since the file was written reads as its default
            theirs["config"] = to_dict(from_dict(LearnerConfig, theirs["config"]))
        except (KeyError, TypeError, ValueError, UserError):
            pass  # a foreign config: the comparison below names it
        for key in sorted(set(ours) - {"num_updates"}):
            if json.dumps(theirs.get(key), sort_keys=True) != json.dumps(ours[key], sort_keys=True):
                raise UserError(
                    f"checkpoint {path} has a different {key} than this learner "
                    f"({theirs.get(key)!r} vs {ours[key]!r}); load it into a learner built with the same settings"
                )
        self.load_state_dict({k[len("model/") :]: v for k, v in tensors.items() if k.startswith("model/")})
        for name, opt in self.optimizers().items():
            optimizer_from_flat(f"opt/{name}", opt, tensors, with_step_kernel(meta["optimizers"][name], opt))
        self.num_updates = int(theirs.get("num_updates", 0))


class MaxInfoSACLearner(SACLearner):
    """MaxInfoSAC with the TacEx modality-weighted information gain (eq. 4, or as the intrinsic reward).

    Args:
        spec: Observation modalities and shapes.
        action_dim: Size of the action.
        weights: Modality weights omega (each weighted modality must be in ``spec``).
        cfg: Learner configuration (``cfg.dynamics.bonus`` picks eq. 4 or the intrinsic reward).
        device: Torch device.
    """

    kind = "maxinfosac"
    tactile_target = "features"
    curiosity: Curiosity  # always built here

    def __init__(
        self,
        spec: ObservationSpec,
        action_dim: int,
        weights: ModalityWeights,
        cfg: LearnerConfig = LearnerConfig(),
        device: str | torch.device = "cpu",
    ) -> None:
        super().__init__(spec, action_dim, cfg, device)
        self.weights = weights
        dims = self.encoder.dims
        missing = [m for m in ("visual", "tactile", "latent") if getattr(weights, m) > 0 and m not in dims]
        if missing:
            raise ValueError(
                f"--weights {weights} weight the {', '.join(missing)} modality, which this learner "
                f"does not observe; observed modalities: {sorted(dims)}"
            )
        self.curiosity = Curiosity(
            spec,
            dims,
            action_dim,
            weights,
            cfg.dynamics,
            self.tactile_target,
            cfg.encoder.frozen_dim,
            cfg.encoder.frozen,
        ).to(device)
        self.target_actor = copy.deepcopy(self.actor).requires_grad_(False)

    @property
    def dynamics(self):
        """The ensemble dynamics model."""
        return self.curiosity.dynamics

    @property
    def lam(self) -> torch.Tensor:
        """The information-gain temperature lambda."""
        return self.curiosity.lam

    @torch.no_grad()
    def information_gain(self, obs: Observation, actions: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per transition: the bonus (z-scored weighted gain, no lambda), each modality's I^k and ||sigma^k||.

        Reads the statistics as they stand and changes nothing (diagnostics, tests).

        Args:
            obs: Observations s on this learner's device.
            actions: Actions a (B, action_dim).
        """
        from tacex_dsrl.bonus import modality_disagreement

        cur = self.curiosity
        feats = cur.features(obs, self.encoder(obs))
        preds = cur.predict(feats, actions)  # one ensemble pass for the bonus and the sigmas
        z, parts = cur.bonus_of(preds)
        sigmas = modality_disagreement({k: v for k, v in preds.items() if k != "reward"})
        return {
            "bonus": z,
            **{f"gain/{k}": v for k, v in parts.items()},
            **{f"sigma/{k}": v for k, v in sigmas.items()},
        }

    def describe(self) -> dict:
        return {**super().describe(), "weights": str(self.weights)}


class SummedTaxelMaxInfoSACLearner(MaxInfoSACLearner):
    """MaxInfoSAC whose tactile prediction target is the summed taxel signal.

    The ensemble predicts log(1 + sum of the next map's normal forces), one
    number instead of the spatial tactile features, so its disagreement
    carries no contact-location information: the paper's summed-taxel
    disagreement control.
    """

    kind = "summed_taxel_maxinfosac"
    tactile_target = "summed"


class DrQLearner(SACLearner):
    """SAC with DrQ's random-shift image augmentation (`tacex_dsrl.drq.shift_batch`).

    Args:
        spec: Observation modalities and shapes (needs an image).
        action_dim: Size of the action.
        cfg: Learner configuration (default: paper sizes).
        device: Torch device.
        pad: Shift range in pixels (DrQ: 4 at 84 px).
    """

    kind = "drq"

    def __init__(
        self,
        spec: ObservationSpec,
        action_dim: int,
        cfg: LearnerConfig | None = None,
        device: str | torch.device = "cpu",
        pad: int = 4,
    ) -> None:
        if spec.image_shape is None:
            raise ValueError("DrQ augments images; build it with an ObservationSpec that has image_shape")
        super().__init__(spec, action_dim, cfg or LearnerConfig(), device)
        self.pad = pad

    def augment(self, batch: Batch) -> Batch:
        return shift_batch(batch, self.pad)


class IQLLearner(SACLearner):
    """Implicit Q-learning: an offline learner that never evaluates Q at actions outside the data.

    V is an upper expectile of Q(s, a) over the buffer's actions, Q regresses
    on r + gamma V(s'), and the actor clones the data's actions weighted by
    exp(beta (Q - V)). SAC's entropy temperature is kept but unused. Offline
    SAC bootstraps from the actor's actions, where a frozen buffer cannot
    correct the critic; on the offline control (`experiments/offline_control.py`)
    its Q diverged and its policy never reached the cube.

    Args:
        spec: Observation modalities and shapes.
        action_dim: Size of the action.
        cfg: Learner configuration; ``cfg.sac`` gives widths, learning rates and tau.
        device: Torch device.
        iql: Expectile, temperature and weight bound.
    """

    kind = "iql"

    def __init__(
        self,
        spec: ObservationSpec,
        action_dim: int,
        cfg: LearnerConfig = LearnerConfig(),
        device: str | torch.device = "cpu",
        iql: IQLConfig = IQLConfig(),
    ) -> None:
        super().__init__(spec, action_dim, cfg, device)
        self.iql = iql
        self.value = mlp(self.encoder.out_dim, cfg.sac.hidden, 1).to(device)
        self.value_opt = adam(self.value.parameters(), lr=cfg.sac.critic_lr)

    def update(self, batch: Batch, bonus: bool = True) -> dict[str, float]:
        """One step of V (expectile), Q (TD on V(s')) and the advantage-weighted actor; ``bonus`` is unused."""
        s = concat_features(self.encoder(batch.obs))
        sd = s.detach()
        with torch.no_grad():
            s2 = concat_features(self.encoder(batch.next_obs))
            target = batch.rewards + batch.discounts * (1.0 - batch.dones) * self.value(s2).squeeze(-1)
            target_q = torch.min(*self.target_critic(sd, batch.actions))
        v = self.value(sd).squeeze(-1)
        v_loss, info = losses.expectile_loss(target_q - v, self.iql.expectile)
        self.value_opt.zero_grad(set_to_none=True)
        v_loss.backward()
        self.value_opt.step()
        q1, q2 = self.critic(s, batch.actions)
        c_loss, c_info = losses.critic_loss(q1, q2, target)
        self.critic_opt.zero_grad(set_to_none=True)
        c_loss.backward()
        self.critic_opt.step()
        a_loss, a_info = losses.advantage_weighted_loss(
            self.actor.log_prob(sd, batch.actions), target_q - v.detach(), self.iql.temperature, self.iql.max_weight
        )
        self.actor_opt.zero_grad(set_to_none=True)
        a_loss.backward()
        self.actor_opt.step()
        soft_update(self.target_critic, self.critic, self.cfg.sac.tau)
        self.num_updates += 1
        return {**info, **c_info, **a_info}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {**super().optimizers(), "value_opt": self.value_opt}

    def describe(self) -> dict:
        return {**super().describe(), "iql": to_dict(self.iql)}


LEARNERS: dict[str, type[SACLearner]] = {
    cls.kind: cls for cls in (SACLearner, MaxInfoSACLearner, SummedTaxelMaxInfoSACLearner, DrQLearner, IQLLearner)
}


def load_learner(path: str | Path, device: str | torch.device = "cpu") -> SACLearner:
    """Builds the learner a checkpoint describes and loads it.

    Args:
        path: A file written by ``SACLearner.save``.
        device: Torch device.
    """
    _, meta = load_tensors(path)
    desc = meta["learner"]
    spec = ObservationSpec.from_dict(desc["spec"])
    cfg = from_dict(LearnerConfig, desc["config"])
    if desc["kind"] not in LEARNERS:
        raise UserError(f"checkpoint {path} holds an unknown learner kind {desc['kind']!r}; known: {sorted(LEARNERS)}")
    cls = LEARNERS[desc["kind"]]
    learner: SACLearner
    if issubclass(cls, MaxInfoSACLearner):  # its describe() always writes "weights"
        learner = cls(spec, desc["action_dim"], parse_weights(desc["weights"]), cfg, device)
    elif issubclass(cls, IQLLearner):
        learner = cls(spec, desc["action_dim"], cfg, device, from_dict(IQLConfig, desc["iql"]))
    else:
        learner = cls(spec, desc["action_dim"], cfg, device)
    learner.load(path)
    return learner
