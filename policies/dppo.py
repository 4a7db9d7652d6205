"""DPPO: policy-gradient fine-tuning of a LeRobot policy's action head through its denoising chain.

Each denoising step becomes a Gaussian transition x_{k+1} ~ N(mean_k(x_k), sigma^2 I),
so the chain x_0 -> x_K is a sequence of MDP steps with tractable
log-densities (DPPO, ``irom-lab/dppo``; the authors' π0 variant,
``jaxrl2/agents/pixel_dppo`` in ``jayin92/tacex``):

- π0 (``PI0DenoisingChain``): mean_k = x_k + dt v_theta(x_k, t_k), dt = -1/K,
  t_k = 1 + k dt, sigma = 0.1, K = 10. Everything runs inside LeRobot 0.6.1's own
  π0 modules: ``embed_prefix`` and ``paligemma_with_expert.forward`` build the
  prefix KV cache once per observation (as ``sample_actions`` does) and every
  step's velocity is LeRobot's ``denoise_step`` on it.
- Diffusion with DDIM (``DiffusionDenoisingChain``): mean_k = the policy's
  deterministic DDIM step (eta 0), whose std 0 is raised to DPPO's minimum 0.1;
  the observation encoding (global condition) is computed once.

With sigma = 0 and the trained parameters throughout, either chain is exactly
the policy's own LeRobot sampler, which is what ``save_pretrained``'s output runs.

Only the last ``finetune_steps`` (5) transitions use the parameters being
trained; the earlier ones use a frozen snapshot of them, taken when the chain
is built (``torch.func.functional_call`` swaps it in). ``scope`` picks which
parameters train (``SCOPE_PREFIXES``).

The chain is a deterministic function of its Gaussian draws, passed as one
tensor ``noise`` (B, K + 1, *action shape): ``noise[:, 0]`` is x_0 and
``noise[:, k + 1]`` the standard-normal draw of step k, so ``decode(observation,
noise)`` is the project's one VLA interface; a rollout stores the fine-tuned
steps' states to recompute their log-densities under new parameters.

The PPO part: chunk-level GAE (``tacex_dsrl.ppo.gae``) gives one advantage per
query; fine-tuned step j of ``n`` gets it discounted by gamma_denoise ** (n - 1 - j)
(the final step undiscounted), and each step's ratio enters the clipped
objective (clip 1e-2). The chain log-prob is the sum of those steps' Gaussian
log-densities. A value network on the learner's observation (the project's
``Encoder``) trains with its own optimizer (lr 1e-3; the policy's at 5e-5).
"""

from __future__ import annotations

import abc
import copy
import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, cast

import torch
from torch import nn

from tacex_dsrl.config import EncoderConfig, to_dict
from tacex_dsrl.errors import UserError
from tacex_dsrl.networks import Encoder, concat_features, mlp
from tacex_dsrl.ppo import clipped_surrogate, gae, normalize_advantages, value_loss
from tacex_dsrl.types import Observation, ObservationSpec

_PROJECTIONS = ("action_in_proj.", "action_out_proj.", "action_time_mlp_in.", "action_time_mlp_out.", "state_proj.")
_UNET_HEADS = ("unet.final_conv.", "unet.diffusion_step_encoder.")
# Policy type -> fine-tune scope -> prefixes of the core module's parameter names that train ("": all of them).
# π0's core is PI0Pytorch; Diffusion's is DiffusionModel, whose output projection is the U-Net's final conv
# and whose "action expert" is the whole denoising U-Net (the observation encoder stays frozen).
SCOPE_PREFIXES: dict[str, dict[str, tuple[str, ...]]] = {
    "pi0": {
        "action_out_proj": ("action_out_proj.",),
        "action_projections": _PROJECTIONS,
        "action_expert": (*_PROJECTIONS, "paligemma_with_expert.gemma_expert."),
        "all": ("",),
    },
    "diffusion": {
        "action_out_proj": ("unet.final_conv.",),
        "action_projections": _UNET_HEADS,
        "action_expert": ("unet.",),
        "all": ("",),
    },
}
FINETUNE_SCOPES = tuple(SCOPE_PREFIXES["pi0"])
CHAIN_POLICIES = tuple(SCOPE_PREFIXES)


@dataclass(frozen=True)
class DPPOConfig:
    """DPPO hyperparameters (defaults: issue 12, from DPPO and the authors' π0 variant).

    Args:
        sigma: Std of every denoising transition (0.1).
        num_steps: Denoising steps K (10).
        finetune_steps: The last steps that use the trained parameters (5). Only their draws carry a policy
            gradient: where the outcome is decided earlier in the chain (``policies.toy``'s passage choice: none
            of its variance depends on the last 5 of 10 steps' draws, 7% with all 10) DPPO cannot learn; where
            the late steps matter (the toy's deadline task, ``toy.dppo_env``: speed) it does.
        gamma_denoise: Discount of the advantage over denoising steps (0.9).
        scope: Which parameters train: ``action_out_proj`` (default), ``action_projections``
            (π0: action/state/time projections), ``action_expert`` (π0: those plus the Gemma action
            expert), ``all``; for Diffusion the U-Net's final conv, it plus the step encoder, the whole
            U-Net, everything (``SCOPE_PREFIXES``).
        clip: PPO ratio clip of each denoising step (1e-2).
        actor_lr: Adam learning rate of the fine-tuned π0 parameters (5e-5).
        critic_lr: Adam learning rate of the value network (1e-3).
        epochs: Passes over a rollout per update (not in the issue: DSRL-PPO's 10).
        minibatches: Minibatches per epoch (not in the issue: DSRL-PPO's 4).
        gae_lambda: GAE lambda over chunk transitions (0.95).
        gamma: Per-env-step discount, gamma**k per chunk of k steps (0.999).
        max_grad_norm: Gradient-norm clip of actor and critic (not in the issue: DSRL-PPO's 0.5).
        target_kl: Stop an update before a minibatch whose approximate per-step KL exceeds it; None never.
        ratio_horizon: Actions of the decoded chunk whose densities enter the PPO ratio (DPPO's
            ``reward_horizon``: the executed ones, i.e. the query frequency); None: the whole chunk.
        logprob_clamp: Each action element's log-density is clamped to this range before the ratio
            (DPPO's code: -5, 2).
        normalize_advantages: Standardize the chunk advantages over the rollout.
        hidden: Value MLP widths (the SAC variants' 128,128,128).
        encoder: Value network's observation encoder sizes.
    """

    sigma: float = 0.1
    num_steps: int = 10
    finetune_steps: int = 5
    gamma_denoise: float = 0.9
    scope: str = "action_out_proj"
    clip: float = 1e-2
    actor_lr: float = 5e-5
    critic_lr: float = 1e-3
    epochs: int = 10  # not in the issue: DSRL-PPO's
    minibatches: int = 4  # not in the issue: DSRL-PPO's
    gae_lambda: float = 0.95
    gamma: float = 0.999
    max_grad_norm: float = 0.5  # not in the issue: DSRL-PPO's
    target_kl: float | None = None
    ratio_horizon: int | None = None
    logprob_clamp: tuple[float, float] = (-5.0, 2.0)
    normalize_advantages: bool = True
    hidden: tuple[int, ...] = (128, 128, 128)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)

    def __post_init__(self) -> None:
        if self.scope not in FINETUNE_SCOPES:
            raise UserError(f"unknown DPPO fine-tune scope {self.scope!r}; accepted: {', '.join(FINETUNE_SCOPES)}")
        if not 1 <= self.finetune_steps <= self.num_steps:
            raise UserError(f"DPPO finetune_steps={self.finetune_steps} must lie in 1..num_steps={self.num_steps}")
        positive = {
            "sigma": self.sigma,
            "clip": self.clip,
            "actor_lr": self.actor_lr,
            "critic_lr": self.critic_lr,
            "epochs": self.epochs,
            "minibatches": self.minibatches,
            "max_grad_norm": self.max_grad_norm,
        }
        bad = [f"{k}={v!r}" for k, v in positive.items() if not v > 0]
        if bad:
            raise UserError(f"DPPO settings {', '.join(bad)} must be positive")
        for name in ("gamma_denoise", "gae_lambda", "gamma"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise UserError(f"DPPO {name}={getattr(self, name)!r} must lie in [0, 1]")
        if self.target_kl is not None and not self.target_kl > 0:
            raise UserError(f"DPPO target_kl={self.target_kl!r} must be positive, or None to never stop early")
        if self.ratio_horizon is not None and self.ratio_horizon < 1:
            raise UserError(f"DPPO ratio_horizon={self.ratio_horizon!r} must be >= 1, or None for the whole chunk")
        if not self.logprob_clamp[0] < self.logprob_clamp[1]:
            raise UserError(f"DPPO logprob_clamp={self.logprob_clamp!r} must be (low, high) with low < high")


class Chain(NamedTuple):
    """The fine-tuned part of a sampled denoising chain.

    Args:
        states: x_{K-n}, ..., x_K (B, n + 1, *action shape), n = finetune_steps.
        log_probs: Gaussian log-density of each fine-tuned transition (B, n).
        actions: The normalized action chunk x_K holds (B, chunk, action_dim).
        ratio_log_probs: What each step's PPO ratio compares (B, n): DPPO's per-element log-density,
            clamped to ``cfg.logprob_clamp``, averaged over the executed actions (``DenoisingChain.ratio_terms``).
    """

    states: torch.Tensor
    log_probs: torch.Tensor
    actions: torch.Tensor
    ratio_log_probs: torch.Tensor

    @property
    def log_prob(self) -> torch.Tensor:
        """The chain log-prob: the sum over the fine-tuned steps (B,)."""
        return self.log_probs.sum(-1)


class DPPORollout(NamedTuple):
    """On-policy query transitions for DPPO, time-major (T, E) like ``tacex_dsrl.ppo.Rollout``.

    Args:
        obs: Learner observations (the value network's input) (T, E, ...).
        vla_batch: The policy's pre-processed inputs, each tensor (T * E, ...) in the flattened (T, E) order.
        chains: ``Chain.states`` (T, E, n + 1, *action shape).
        log_probs: ``Chain.ratio_log_probs`` at sampling (T, E, n).
        values, rewards, discounts, terminated, truncated, next_values: as in ``tacex_dsrl.ppo.Rollout``.
    """

    obs: Observation
    vla_batch: dict[str, torch.Tensor]
    chains: torch.Tensor
    log_probs: torch.Tensor
    values: torch.Tensor
    rewards: torch.Tensor
    discounts: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor
    next_values: torch.Tensor


def gaussian_log_density(x: torch.Tensor, mean: torch.Tensor, sigma: float) -> torch.Tensor:
    """log N(x; mean, sigma^2 I) summed over every dimension but the first (B,)."""
    return gaussian_log_densities(x, mean, sigma).flatten(1).sum(-1)


def gaussian_log_densities(x: torch.Tensor, mean: torch.Tensor, sigma: float) -> torch.Tensor:
    """Element-wise log N(x; mean, sigma^2), the shape of ``x``."""
    z = (x - mean) / sigma
    return -0.5 * z.pow(2) - math.log(sigma) - 0.5 * math.log(2 * math.pi)


def denoise_discounts(finetune_steps: int, gamma_denoise: float) -> torch.Tensor:
    """gamma_denoise ** (n - 1 - j) for fine-tuned step j = 0..n-1 (the final step gets 1)."""
    return gamma_denoise ** torch.arange(finetune_steps - 1, -1, -1, dtype=torch.float32)


def scoped_parameters(model: nn.Module, scope: str, policy_type: str = "pi0") -> dict[str, nn.Parameter]:
    """Name -> parameter of a policy's core module inside a fine-tune scope.

    Args:
        model: The core module (π0: ``policy.model``; Diffusion: ``policy.diffusion``).
        scope: One of ``FINETUNE_SCOPES``.
        policy_type: ``pi0`` or ``diffusion``.
    """
    if scope not in FINETUNE_SCOPES:
        raise UserError(f"unknown DPPO fine-tune scope {scope!r}; accepted: {', '.join(FINETUNE_SCOPES)}")
    prefixes = SCOPE_PREFIXES[policy_type][scope]
    return {n: p for n, p in model.named_parameters() if any(n.startswith(pre) for pre in prefixes)}


class _Call(nn.Module):
    """Calls ``fn(module, *args)`` as ``forward``, so ``torch.func.functional_call`` can swap in the snapshot."""

    def __init__(self, model: nn.Module, fn: Any) -> None:
        super().__init__()
        self.model, self.fn = model, fn

    def forward(self, *args):
        return self.fn(self.model, *args)


class Prefix(NamedTuple):
    """What every denoising step shares.

    π0: its padded state, prefix pad mask and KV cache; Diffusion: its global condition.
    """

    state: torch.Tensor | None
    pad_masks: torch.Tensor | None
    past_key_values: Any


class DenoisingChain(nn.Module, abc.ABC):
    """A policy's sampler as a stochastic chain x_{k+1} ~ N(mean_k(x_k), sigma^2 I) with fine-tunable late steps.

    Subclasses say how the shared prefix is computed (``prefix``), what one
    step's mean is (``step_mean``), the noise shape and which actions the final
    state holds. Here: the trainable parameters of the scope, the frozen
    snapshot of them for the early steps, sampling and log-densities.

    Args:
        policy: The LeRobot policy (its selected parameters are made trainable).
        model: The policy's core module whose parameter names the scopes match.
        cfg: DPPO configuration.
    """

    def __init__(self, policy: Any, model: nn.Module, cfg: DPPOConfig) -> None:
        super().__init__()
        self.policy, self.model, self.cfg = policy, model, cfg
        policy.requires_grad_(False)
        self.trainable = scoped_parameters(model, cfg.scope, policy.config.type)
        for p in self.trainable.values():
            p.requires_grad_(True)
        # The frozen snapshot the early steps use: a copy of the trainable tensors as they are now.
        self.snapshot = {f"model.{n}": p.detach().clone() for n, p in self.trainable.items()}
        self.caller = _Call(model, type(self).denoiser_output)

    noise_shape: tuple[int, int, int]

    @staticmethod
    @abc.abstractmethod
    def denoiser_output(
        model: nn.Module, prefix: Prefix, x: torch.Tensor, step: int, chain: DenoisingChain
    ) -> torch.Tensor:
        """The network output at step ``step`` (π0: the velocity; Diffusion: the U-Net's prediction)."""

    @abc.abstractmethod
    def prefix(self, batch: Mapping[str, Any]) -> Prefix:
        """The part of the network every step shares, computed once per observation."""

    @abc.abstractmethod
    def step_mean(self, x: torch.Tensor, output: torch.Tensor, step: int) -> torch.Tensor:
        """The transition mean from x_k and the network output."""

    @abc.abstractmethod
    def actions(self, x: torch.Tensor) -> torch.Tensor:
        """The normalized action chunk a final chain state holds."""

    def mean(self, prefix: Prefix, x: torch.Tensor, step: int, frozen: bool) -> torch.Tensor:
        """The mean of x_{k+1} given x_k, with the trained or (``frozen``) the snapshot parameters.

        Args:
            prefix: Output of ``prefix``.
            x: x_k.
            step: k in 0..K-1.
            frozen: Use the frozen snapshot (the early steps).
        """
        args = (prefix, x, step, self)
        out = torch.func.functional_call(self.caller, self.snapshot, args) if frozen else self.caller(*args)
        return self.step_mean(x, out, step)

    @property
    def prefix_device(self) -> torch.device:
        """The policy parameters' device."""
        return next(self.model.parameters()).device

    @torch.no_grad()
    def sample(self, batch: Mapping[str, Any], noise: torch.Tensor, deterministic: bool = False) -> Chain:
        """Runs the chain from its Gaussian draws.

        Args:
            batch: The policy's pre-processed inputs (B).
            noise: (B, K + 1, *action shape) standard normal; ``noise[:, 0]`` is x_0.
            deterministic: The policy as saved: no per-step noise (sigma = 0) and every step with the
                trained parameters, which is exactly what LeRobot's own sampler of ``save_pretrained``'s
                output computes (a LeRobot policy has one set of weights, so the frozen early steps are
                a training-time device; before any update both are the base policy's sampler).

        Returns:
            The fine-tuned part of the chain, its per-step log-densities and the normalized actions.
        """
        if tuple(noise.shape[1:]) != tuple(self.noise_shape):
            raise ValueError(
                f"DPPO noise must have shape (B, {', '.join(map(str, self.noise_shape))}); got {tuple(noise.shape)}"
            )
        noise = noise.to(self.prefix_device, torch.float32)
        prefix = self.prefix(batch)
        first_ft = self.cfg.num_steps - self.cfg.finetune_steps
        sigma = 0.0 if deterministic else self.cfg.sigma
        x = noise[:, 0]
        states, elements = [], []
        for k in range(self.cfg.num_steps):
            if k == first_ft:
                states.append(x)
            mean = self.mean(prefix, x, k, frozen=k < first_ft and not deterministic)
            x = mean + sigma * noise[:, k + 1]
            if k >= first_ft:
                elements.append(gaussian_log_densities(x, mean, self.cfg.sigma))
                states.append(x)
        dens = torch.stack(elements, 1)
        return Chain(torch.stack(states, 1), dens.flatten(2).sum(-1), self.actions(x), self.ratio_terms(dens))

    def log_densities(self, batch: Mapping[str, Any], states: torch.Tensor) -> torch.Tensor:
        """Element-wise log-densities of stored fine-tuned transitions under the current parameters, with
        gradients (B, n, *action shape).

        Args:
            batch: The policy's pre-processed inputs (B).
            states: ``Chain.states`` (B, n + 1, ...).
        """
        prefix = self.prefix(batch)
        first_ft = self.cfg.num_steps - self.cfg.finetune_steps
        states = states.to(self.prefix_device, torch.float32)
        out = [
            gaussian_log_densities(
                states[:, j + 1], self.mean(prefix, states[:, j], first_ft + j, False), self.cfg.sigma
            )
            for j in range(self.cfg.finetune_steps)
        ]
        return torch.stack(out, 1)

    def log_probs(self, batch: Mapping[str, Any], states: torch.Tensor) -> torch.Tensor:
        """Log-density of each stored fine-tuned transition under the current parameters, with gradients (B, n)."""
        return self.log_densities(batch, states).flatten(2).sum(-1)

    def ratio_terms(self, densities: torch.Tensor) -> torch.Tensor:
        """DPPO's per-step ratio log-prob (B, n): element densities clamped to ``cfg.logprob_clamp``, averaged
        over the executed actions' real dimensions (the first ``cfg.ratio_horizon`` of the chunk).

        A sum over a chunk's hundreds of dimensions makes a ratio clipped at 1e-2
        move for any parameter change (DPPO's code averages for this reason).

        Args:
            densities: ``log_densities`` output (B, n, *action shape).
        """
        low, high = self.cfg.logprob_clamp
        acts = self.actions(densities.flatten(0, 1)).clamp(low, high)  # the chunk's action part, real dims
        if self.cfg.ratio_horizon is not None:
            acts = acts[:, : self.cfg.ratio_horizon]
        return acts.flatten(1).mean(-1).view(densities.shape[:2])


class PI0DenoisingChain(DenoisingChain):
    """π0's flow-matching Euler sampler as the chain: mean_k = x_k + dt v(x_k, t_k), dt = -1/K, t_k = 1 + k dt.

    The prefix is LeRobot's own (``embed_prefix`` and the PaliGemma forward with
    ``use_cache=True``, as ``sample_actions`` runs it); each velocity is
    LeRobot's ``denoise_step`` on that cache.

    Args:
        policy: A loaded LeRobot ``PI0Policy``.
        cfg: DPPO configuration.
    """

    def __init__(self, policy: Any, cfg: DPPOConfig = DPPOConfig()) -> None:
        _check_type(policy, ("pi0",))
        super().__init__(policy, policy.model, cfg)
        c = policy.config
        self.noise_shape = (cfg.num_steps + 1, c.chunk_size, c.max_action_dim)

    def prefix(self, batch: Mapping[str, Any]) -> Prefix:
        """Runs the vision-language prefix once and returns its KV cache (gradients only with scope ``all``).

        Args:
            batch: π0's pre-processed inputs.
        """
        from lerobot.policies.pi0 import modeling_pi0 as m

        pol, model = self.policy, cast(Any, self.model)  # LeRobot's PI0Pytorch (untyped)
        images, img_masks = pol._preprocess_images(batch)
        tokens, masks = batch[m.OBS_LANGUAGE_TOKENS], batch[m.OBS_LANGUAGE_ATTENTION_MASK]
        state = pol.prepare_state(batch)
        with torch.set_grad_enabled(self.cfg.scope == "all" and torch.is_grad_enabled()):
            embs, pad_masks, att_masks = model.embed_prefix(images, img_masks, tokens, masks)
            att_4d = m.prepare_attention_masks_4d(m.make_att_2d_masks(pad_masks, att_masks))
            position_ids = torch.cumsum(pad_masks, dim=1) - 1
            model.paligemma_with_expert.paligemma.model.language_model.config._attn_implementation = "eager"  # noqa: SLF001
            _, kv = model.paligemma_with_expert.forward(
                attention_mask=att_4d,
                position_ids=position_ids,
                past_key_values=None,
                inputs_embeds=[embs, None],
                use_cache=True,
            )
        return Prefix(state, pad_masks, kv)

    @staticmethod
    def denoiser_output(model, prefix, x, step, chain):
        t = torch.full((x.shape[0],), 1.0 - step / chain.cfg.num_steps, dtype=torch.float32, device=x.device)
        return model.denoise_step(prefix.state, prefix.pad_masks, prefix.past_key_values, x, t)

    def step_mean(self, x: torch.Tensor, output: torch.Tensor, step: int) -> torch.Tensor:
        return x + (-1.0 / self.cfg.num_steps) * output

    def actions(self, x: torch.Tensor) -> torch.Tensor:
        return x[..., : self.policy.config.output_features["action"].shape[0]]


class DiffusionDenoisingChain(DenoisingChain):
    """LeRobot's Diffusion policy with DDIM as the chain: mean_k = the deterministic DDIM step (eta 0), std sigma.

    With eta 0 DDIM's own std is 0, so every step takes DPPO's minimum std
    (``cfg.sigma``, 0.1). The observation encoding (the global condition) is
    computed once and shared, as ``generate_actions`` does; each step runs the
    policy's U-Net and a copy of its scheduler set to ``cfg.num_steps`` steps.

    Args:
        policy: A loaded LeRobot ``DiffusionPolicy`` with ``noise_scheduler_type`` DDIM.
        cfg: DPPO configuration.
    """

    def __init__(self, policy: Any, cfg: DPPOConfig = DPPOConfig()) -> None:
        _check_type(policy, ("diffusion",))
        if policy.config.noise_scheduler_type != "DDIM":
            raise UserError(
                f"DPPO needs a Diffusion policy with the DDIM scheduler; this one uses "
                f'{policy.config.noise_scheduler_type} (set "noise_scheduler_type": "DDIM")'
            )
        super().__init__(policy, policy.diffusion, cfg)
        c = policy.config
        self.noise_shape = (cfg.num_steps + 1, c.horizon, c.action_feature.shape[0])
        self.scheduler = copy.deepcopy(policy.diffusion.noise_scheduler)  # its own timesteps; the policy's stay
        self.scheduler.set_timesteps(cfg.num_steps)

    def prefix(self, batch: Mapping[str, Any]) -> Prefix:
        """The global condition (state, environment state, image features), once per observation.

        Args:
            batch: Pre-processed inputs with the observation-step axis (B, n_obs_steps, ...).
        """
        batch = dict(batch)
        if self.policy.config.image_features:
            batch["observation.images"] = torch.stack(
                [batch[k] if batch[k].ndim == 5 else batch[k][:, None] for k in self.policy.config.image_features],
                dim=-4,
            )
        with torch.set_grad_enabled(self.cfg.scope == "all" and torch.is_grad_enabled()):
            return Prefix(None, None, cast(Any, self.model)._prepare_global_conditioning(batch))

    @staticmethod
    def denoiser_output(model, prefix, x, step, chain):
        t = chain.scheduler.timesteps[step]
        return model.unet(
            x, torch.full(x.shape[:1], int(t), dtype=torch.long, device=x.device), global_cond=prefix.past_key_values
        )

    def step_mean(self, x: torch.Tensor, output: torch.Tensor, step: int) -> torch.Tensor:
        return self.scheduler.step(output, self.scheduler.timesteps[step], x).prev_sample

    def actions(self, x: torch.Tensor) -> torch.Tensor:
        start = self.policy.config.n_obs_steps - 1
        return x[:, start : start + self.policy.config.n_action_steps]


def _check_type(policy: Any, accepted: tuple[str, ...]) -> None:
    kind = getattr(getattr(policy, "config", None), "type", type(policy).__name__)
    if kind not in accepted:
        raise UserError(
            f"policy type {kind!r} has no denoising chain DPPO can fine-tune; accepted: {', '.join(accepted)}"
        )


def make_chain(policy: Any, cfg: DPPOConfig = DPPOConfig()) -> DenoisingChain:
    """The DPPO chain of a loaded LeRobot policy (π0, or Diffusion with DDIM).

    Args:
        policy: The policy.
        cfg: DPPO configuration.

    Raises:
        UserError: The policy has no denoising chain DPPO supports.
    """
    _check_type(policy, CHAIN_POLICIES)
    cls = PI0DenoisingChain if policy.config.type == "pi0" else DiffusionDenoisingChain
    return cls(policy, cfg)


class DPPOLearner(nn.Module):
    """DPPO over a denoising chain: the fine-tuned policy parameters (actor) and a value network (critic).

    Args:
        chain: The policy's denoising chain (``make_chain``).
        spec: The learner observation the value network reads.
        cfg: DPPO configuration (must be the chain's).
        device: Device of the value network.
    """

    kind = "dppo"

    def __init__(
        self,
        chain: DenoisingChain,
        spec: ObservationSpec,
        cfg: DPPOConfig | None = None,
        device: str | torch.device = "cpu",
    ) -> None:
        super().__init__()
        cfg = cfg or chain.cfg
        if cfg != chain.cfg:
            raise ValueError("DPPOLearner's config must be the one its chain was built with")
        self.chain, self.spec, self.cfg = chain, spec, cfg
        self.encoder = Encoder(spec, cfg.encoder).to(device)
        self.value_head = mlp(self.encoder.out_dim, cfg.hidden, 1).to(device)
        self.device = torch.device(device)
        self.actor_opt = torch.optim.Adam(list(chain.trainable.values()), lr=cfg.actor_lr)
        self.critic_opt = torch.optim.Adam(
            [*self.encoder.parameters(), *self.value_head.parameters()], lr=cfg.critic_lr
        )
        self.num_updates = 0

    def _value(self, obs: Observation) -> torch.Tensor:
        return self.value_head(concat_features(self.encoder(obs.to(self.device)))).squeeze(-1)

    @torch.no_grad()
    def value(self, obs: Observation) -> torch.Tensor:
        """V(s) (B,) on the learner observation."""
        return self._value(obs)

    def update(self, rollout: DPPORollout, generator: torch.Generator | None = None) -> dict[str, float]:
        """PPO epochs over one rollout: chunk GAE, denoising-discounted per-step clipped objective, value loss.

        Args:
            rollout: Time-major query transitions.
            generator: RNG of the minibatch permutations.

        Returns:
            Logging info of the last minibatch, plus ``ppo/minibatch_steps`` and ``ppo/early_stop``.
        """
        cfg, r = self.cfg, rollout
        f = lambda x: x.to(self.device, torch.float32)  # noqa: E731
        adv, returns = gae(
            f(r.rewards), f(r.values), f(r.next_values), f(r.discounts), f(r.terminated), f(r.truncated), cfg.gae_lambda
        )
        n = adv.numel()
        adv, returns = adv.reshape(n), returns.reshape(n)
        adv_used = normalize_advantages(adv) if cfg.normalize_advantages else adv
        obs = Observation(*(None if x is None else x.reshape(n, *x.shape[2:]) for x in r.obs))
        chains = r.chains.reshape(n, *r.chains.shape[2:])
        old = r.log_probs.reshape(n, -1).to(self.chain.prefix_device, torch.float32)
        weights = denoise_discounts(cfg.finetune_steps, cfg.gamma_denoise).to(old.device)
        info: dict[str, float] = {}
        size, steps, stop = math.ceil(n / cfg.minibatches), 0, False
        for _ in range(cfg.epochs):
            for idx in torch.randperm(n, generator=generator).split(size):
                batch = {k: v[idx.to(v.device)] if torch.is_tensor(v) else v for k, v in r.vla_batch.items()}
                dens = self.chain.log_densities(batch, chains[idx])
                log_probs = dens.flatten(2).sum(-1)
                step_adv = adv_used[idx].to(old.device)[:, None] * weights
                pg, info = clipped_surrogate(self.chain.ratio_terms(dens), old[idx.to(old.device)], step_adv, cfg.clip)
                if cfg.target_kl is not None and info["ppo/approx_kl"] > cfg.target_kl:
                    stop = True
                    break
                vf, v_info = value_loss(
                    self._value(Observation(*(None if x is None else x[idx] for x in obs))), returns[idx]
                )
                info.update(
                    v_info,
                    **{"losses/policy": pg.item(), "dppo/chain_log_prob": log_probs.detach().sum(-1).mean().item()},
                )
                self.actor_opt.zero_grad(set_to_none=True)
                self.critic_opt.zero_grad(set_to_none=True)
                (pg + vf).backward()  # disjoint parameters: each optimizer only sees its own gradients
                info["dppo/actor_grad_norm"] = nn.utils.clip_grad_norm_(
                    list(self.chain.trainable.values()), cfg.max_grad_norm
                ).item()
                nn.utils.clip_grad_norm_([*self.encoder.parameters(), *self.value_head.parameters()], cfg.max_grad_norm)
                self.actor_opt.step()
                self.critic_opt.step()
                steps += 1
            if stop:
                break
        self.num_updates += 1
        return {
            **info,
            "ppo/minibatch_steps": float(steps),
            "ppo/early_stop": float(stop),
            "ppo/return_mean": returns.mean().item(),
        }


class DPPODecoder:
    """A DPPO-fine-tuned policy behind the project's one VLA interface, ``decode(observation, noise)``.

    ``noise`` holds all the chain's Gaussian draws (``noise_shape``). Build it
    from a ``policies.vla.VLADecoder`` with ``from_vla``.

    Args:
        policy: The LeRobot policy (π0, or Diffusion with DDIM).
        preprocess: Env observation -> the policy's pre-processed input batch.
        postprocessor: The policy's saved post-processor (unnormalization).
        preprocessor: The policy's saved pre-processor, saved beside the fine-tuned policy.
        cfg: DPPO configuration.
    """

    def __init__(
        self, policy: Any, preprocess: Any, postprocessor: Any, preprocessor: Any = None, cfg: DPPOConfig = DPPOConfig()
    ) -> None:
        self.chain = make_chain(policy, cfg)
        self.policy, self.preprocess = policy, preprocess
        self.preprocessor, self.postprocessor = preprocessor, postprocessor

    @classmethod
    def from_vla(cls, decoder: Any, cfg: DPPOConfig = DPPOConfig()) -> DPPODecoder:
        """Wraps a ``policies.vla.VLADecoder`` (its observation mapping and processors)."""
        return cls(decoder.policy, decoder.preprocess, decoder.postprocessor, decoder.preprocessor, cfg)

    @property
    def noise_shape(self) -> tuple[int, ...]:
        """(K + 1, *the policy's noise shape)."""
        return tuple(self.chain.noise_shape)

    def sample_noise(self, batch_size: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """All of a chain's standard-normal draws, (B, K + 1, ...)."""
        return torch.randn(batch_size, *self.noise_shape, generator=generator)

    def sample(
        self, observation: Mapping[str, Any], noise: torch.Tensor, deterministic: bool = False
    ) -> tuple[dict[str, Any], Chain, torch.Tensor]:
        """(pre-processed batch, chain, env actions (B, chunk, action_dim)) for one query.

        Args:
            observation: Env observation dict, unbatched or batched.
            noise: The chain's draws.
            deterministic: The saved policy's own sampler (no per-step noise, trained parameters throughout).
        """
        batch = self.preprocess(observation)
        chain = self.chain.sample(batch, noise, deterministic)
        return batch, chain, self.postprocessor(chain.actions).float()

    @torch.no_grad()
    def decode(self, observation: Mapping[str, Any], noise: torch.Tensor) -> torch.Tensor:
        """Env actions (B, chunk, action_dim) of the stochastic chain with the given draws."""
        return self.sample(observation, noise)[2]

    def mean_decoder(self) -> MeanChainDecoder:
        """The policy DPPO trains, without its per-step noise, behind ``decode(observation, x_0)``."""
        return MeanChainDecoder(self)

    def save_pretrained(self, directory: str | Path) -> Path:
        """Writes the fine-tuned policy as a LeRobot policy directory (config, safetensors, processors).

        The config's ``num_inference_steps`` becomes DPPO's ``num_steps``, so
        LeRobot's own sampler runs the chain it was fine-tuned in (without the
        per-step noise). ``from_pretrained`` and ``tacex-dsrl eval --policy DIR``
        load it; ``push_to_hub`` can upload it.

        Args:
            directory: Output directory.
        """
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        self.policy.config.num_inference_steps = self.chain.cfg.num_steps
        if self.policy.config.type == "diffusion":
            self.policy.diffusion.num_inference_steps = self.chain.cfg.num_steps
        self.policy.save_pretrained(directory)
        for processor in (self.preprocessor, self.postprocessor):
            if processor is not None:
                processor.save_pretrained(directory)
        return directory


class MeanChainDecoder:
    """DPPO's evaluation sampler: the training chain with every per-step draw 0, from a given x_0.

    The early steps run the frozen snapshot and the last ``finetune_steps`` the
    trained parameters, exactly as in training (DPPO evaluates its fine-tuned
    copy this way: base network for the early steps, fine-tuned one for the
    late ones, no noise). Before any update it is the policy's own LeRobot
    sampler. ``DPPODecoder.save_pretrained``'s LeRobot policy has one set of
    weights and runs the trained ones at every step, so it equals this sampler
    only when ``finetune_steps == num_steps``.

    Args:
        dppo: The DPPO decoder.
    """

    def __init__(self, dppo: DPPODecoder) -> None:
        self.dppo = dppo

    @property
    def noise_shape(self) -> tuple[int, ...]:
        """The shape of x_0, the policy's own noise shape."""
        return self.dppo.noise_shape[1:]

    @torch.no_grad()
    def decode(self, observation: Mapping[str, Any], noise: torch.Tensor) -> torch.Tensor:
        """Env actions (B, chunk, action_dim) of the noise-free chain from x_0 = ``noise`` (B, *noise_shape)."""
        draws = torch.zeros(noise.shape[0], *self.dppo.noise_shape, dtype=torch.float32)
        draws[:, 0] = noise
        return self.dppo.sample(observation, draws)[2]


def save_learner(learner: DPPOLearner, path: str | Path) -> None:
    """Saves what a resumed DPPO run needs beyond the policy directory: the trained policy tensors, the frozen
    snapshot, the value network, both optimizers and the update count, atomically to one safetensors file.

    Args:
        learner: The learner.
        path: Destination ``.safetensors`` file.
    """
    from tacex_dsrl.checkpoint import optimizer_to_flat, save_tensors

    chain = learner.chain
    tensors: dict[str, torch.Tensor] = {f"trainable/{n}": p for n, p in chain.trainable.items()}
    tensors |= {f"snapshot/{n}": p for n, p in chain.snapshot.items()}
    tensors |= {f"value/encoder/{k}": v for k, v in learner.encoder.state_dict().items()}
    tensors |= {f"value/head/{k}": v for k, v in learner.value_head.state_dict().items()}
    meta = {
        "learner": {
            "kind": learner.kind,
            "config": to_dict(learner.cfg),
            "num_updates": learner.num_updates,
            "spec": dataclasses.asdict(learner.spec),
        },
        "optimizers": {},
    }
    for name, opt in (("actor_opt", learner.actor_opt), ("critic_opt", learner.critic_opt)):
        flat, desc = optimizer_to_flat(f"opt/{name}", opt)
        tensors |= flat
        meta["optimizers"][name] = desc
    save_tensors(path, tensors, meta)


def load_learner(learner: DPPOLearner, path: str | Path) -> None:
    """Restores ``save_learner``'s file into a learner built with the same settings.

    Args:
        learner: A learner over the same policy type, scope and config.
        path: A file written by ``save_learner``.

    Raises:
        UserError: The file was saved with another config or observation spec.
    """
    from tacex_dsrl.checkpoint import load_tensors, optimizer_from_flat

    tensors, meta = load_tensors(path)
    theirs = meta.get("learner", {})
    ours = {"kind": learner.kind, "config": to_dict(learner.cfg), "spec": dataclasses.asdict(learner.spec)}
    for key, value in ours.items():
        if json.dumps(theirs.get(key), sort_keys=True) != json.dumps(value, sort_keys=True):
            raise UserError(
                f"checkpoint {path} has a different {key} than this DPPO learner "
                f"({theirs.get(key)!r} vs {value!r}); resume with the settings it was saved with"
            )
    with torch.no_grad():
        for n, p in learner.chain.trainable.items():
            p.copy_(tensors[f"trainable/{n}"])
        for n, frozen in learner.chain.snapshot.items():
            frozen.copy_(tensors[f"snapshot/{n}"])
    learner.encoder.load_state_dict(
        {k[len("value/encoder/") :]: v for k, v in tensors.items() if k.startswith("value/encoder/")}
    )
    learner.value_head.load_state_dict(
        {k[len("value/head/") :]: v for k, v in tensors.items() if k.startswith("value/head/")}
    )
    for name, opt in (("actor_opt", learner.actor_opt), ("critic_opt", learner.critic_opt)):
        optimizer_from_flat(f"opt/{name}", opt, tensors, meta["optimizers"][name])
    learner.num_updates = int(theirs.get("num_updates", 0))


class ChunkAsNoise:
    """A ``ChunkedEnv`` decoder whose "noise" is the action chunk DPPO already sampled (the chain is stored)."""

    @staticmethod
    def decode(observation: Mapping[str, Any], chunk: torch.Tensor) -> torch.Tensor:
        return chunk


def collect_dppo_rollout(
    env: Any,
    dppo: DPPODecoder,
    learner: DPPOLearner,
    spec: ObservationSpec,
    queries: int,
    cursor: Any,
    seed: int,
    generator: torch.Generator,
) -> tuple[DPPORollout, Any, list[dict]]:
    """Collects a DPPO rollout through the shared on-policy loop body (``ppo_train.collect_queries``).

    Args:
        env: A ``ChunkedEnv`` over ``ChunkAsNoise`` (its step action is the env action chunk).
        dppo: Samples the chain and its actions.
        learner: The value network.
        spec: The learner's modalities.
        queries: Transitions to collect.
        cursor: Where the previous rollout stopped (``ppo_train.Cursor``).
        seed: Run seed (episode reset seeds).
        generator: RNG of the chain's draws.
    """
    from tacex_dsrl.ppo_train import collect_queries

    def act(env_obs: Any, o: Observation) -> tuple[torch.Tensor, tuple]:
        batch, chain, actions = dppo.sample(env_obs, dppo.sample_noise(1, generator))
        return actions, (batch, chain.states[0], chain.ratio_log_probs[0])

    q, cursor, finished = collect_queries(
        env, act, learner.value, spec, queries, learner.cfg.gamma, cursor, seed, learner.device
    )
    batches, states, log_probs = zip(*q.records)
    vla = {k: torch.cat([b[k] for b in batches]) for k, v in batches[0].items() if torch.is_tensor(v)}
    rollout = DPPORollout(
        q.obs,
        vla,
        torch.stack(states)[:, None],
        torch.stack(log_probs)[:, None],
        q.values,
        q.rewards,
        q.discounts,
        q.terminated,
        q.truncated,
        q.next_values,
    )
    return rollout, cursor, finished


def train_dppo(
    env: Any, dppo: DPPODecoder, spec: ObservationSpec, run: Any, queries_per_rollout: int, on_update: Any = None
) -> tuple[DPPOLearner, list[dict]]:
    """Fine-tunes ``dppo``'s policy in place with DPPO; returns (learner, per-update history).

    Args:
        env: The task env (dict observations).
        dppo: The policy's DPPO decoder (its chain's config is the learner's).
        spec: The value network's modalities.
        run: A ``tacex_dsrl.ppo_train.PPORunConfig`` (budget, chunk length, seed, device; evaluation is the
            caller's: save the policy and evaluate it like any other).
        queries_per_rollout: Chunk transitions per update.
        on_update: Called with each update's history record.
    """
    from tacex_dsrl.ppo_train import episode_record, reset
    from tacex_dsrl.rollout import ChunkedEnv

    torch.manual_seed(run.seed)
    learner = DPPOLearner(dppo.chain, spec, device=run.device)
    chunked = ChunkedEnv(env, ChunkAsNoise(), run.query_frequency)
    draws, order = torch.Generator().manual_seed(run.seed), torch.Generator().manual_seed(run.seed + 1)
    cursor, history = reset(chunked, run.seed, 0), []
    while cursor.env_step < run.total_env_steps:
        rollout, cursor, finished = collect_dppo_rollout(
            chunked, dppo, learner, spec, queries_per_rollout, cursor, run.seed, draws
        )
        record = episode_record(cursor, finished, learner.update(rollout, order))
        history.append(record)
        if on_update is not None:
            on_update(record)
    return learner, history


def dppo_config(**overrides: Any) -> DPPOConfig:
    """``DPPOConfig`` with ``overrides`` (a user's unknown field is one sentence, not a TypeError).

    Args:
        **overrides: Field -> value.
    """
    names = {f.name for f in dataclasses.fields(DPPOConfig)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise UserError(f"unknown DPPO setting(s) {', '.join(unknown)}; accepted: {', '.join(sorted(names))}")
    return DPPOConfig(**overrides)
