"""``tacex-dsrl train --variant dsrl-ppo``: the run-directory side of DSRL-PPO, which ``app.train`` dispatches to.

DSRL-PPO steers the frozen VLA's initial noise with PPO (``tacex_dsrl.ppo``)
instead of SAC. It observes what DSRL-SAC observes (camera image + proprio
state, no touch, no bonus) through the same encoder, and its run directory is
laid out as every variant's (``app.train``): ``config.json`` (``learner`` is the
``PPOConfig``, ``run`` the ``PPORunConfig``), ``metrics.jsonl``, ``tensorboard/``,
``checkpoints/`` (written at rollout ends; ``tacex_dsrl.ppo_train.train_ppo_run``
says how an episode crossing one is handled), ``steering_head/`` and
``summary.json`` (``gradient_steps`` counts PPO updates, one per rollout).

The steering head is the SAC ``SteeringHead`` format, so ``tacex-dsrl eval
--steering-head`` and ``push`` take it unchanged: its actor MLP outputs (mean,
log-std) and the PPO policy has a mean MLP and a state-independent log-std, so
the mean's layers are copied and the log-std rows get zero weights and the bias
whose bounded log-std (``Actor``'s smooth map onto [log_std_min, log_std_max])
equals the PPO log-std. The deterministic action (the squashed mean, what
evaluation uses) is the PPO learner's exactly; the log-std too, up to float
rounding, within the head's bounds (one outside them is clipped just inside).
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tacex_dsrl.config import LearnerConfig, SACConfig, to_dict
from tacex_dsrl.dsrl import DSRLConfig, RunState, episode_seed, evaluate_base
from tacex_dsrl.errors import UserError
from tacex_dsrl.ppo import PPOConfig, PPOLearner
from tacex_dsrl.ppo_train import OnPolicyMethod, PPORunConfig, ppo_method, run_on_policy
from tacex_dsrl.rollout import ChunkedEnv
from tacex_dsrl.types import ObservationSpec

PPO_VARIANTS = {
    "dsrl-ppo": "PPO over the frozen VLA's noise space (image + state; the VLA is untouched)",
    "dppo": "DPPO: PPO through the VLA's denoising chain, fine-tuning its action head",
}
DPPO_OUTPUT = "policy"  # the fine-tuned VLA's LeRobot policy directory inside the run directory


@dataclass(frozen=True)
class DPPOSettings:
    """A DPPO run's learner settings: the DPPO hyperparameters and the rollout size.

    Args:
        dppo: ``policies.dppo.DPPOConfig`` (its ``scope`` picks what trains; an unknown one is refused there).
        queries_per_rollout: Chunk transitions per update (DSRL-PPO's 512).

    Raises:
        UserError: Fewer queries than the config's minibatches.
    """

    dppo: Any = None
    queries_per_rollout: int = 512

    def __post_init__(self) -> None:
        from policies.dppo import DPPOConfig

        if self.dppo is None:
            object.__setattr__(self, "dppo", DPPOConfig())
        if not self.queries_per_rollout >= self.dppo.minibatches:
            raise UserError(
                f"DPPO minibatches={self.dppo.minibatches} exceeds queries_per_rollout="
                f"{self.queries_per_rollout}; each minibatch needs at least one query"
            )

    def to_dict(self) -> dict[str, Any]:
        """The ``learner`` entry of the run's config.json."""
        return {"dppo": to_dict(self.dppo), "queries_per_rollout": self.queries_per_rollout}


def ppo_config(learner_cfg: Any, variant: str = "dsrl-ppo") -> Any:
    """A PPO variant's settings: ``PPOConfig`` (dsrl-ppo) or ``DPPOSettings`` (dppo) as given; the default
    ``LearnerConfig`` stands for the variant's defaults.

    Args:
        learner_cfg: What the caller passed as the learner configuration.
        variant: ``"dsrl-ppo"`` or ``"dppo"``.

    Raises:
        UserError: Settings of another kind (a customised SAC ``LearnerConfig`` means nothing to PPO).
    """
    kind = DPPOSettings if variant == "dppo" else PPOConfig
    if isinstance(learner_cfg, kind):
        return learner_cfg
    if isinstance(learner_cfg, LearnerConfig) and learner_cfg == LearnerConfig():
        return kind()
    raise UserError(
        f"--variant {variant} takes {kind.__name__} settings (--rollout-queries), not "
        f"{type(learner_cfg).__name__} (--batch-size, --utd, --warmup are DSRL-SAC options)"
    )


def run_config(cfg: DSRLConfig, query_frequency: int = PPORunConfig.query_frequency) -> PPORunConfig:
    """The PPO run schedule of a DSRL schedule: the same budget, intervals, seeds, device and image size.

    Args:
        cfg: The schedule every variant is given (``replay_capacity`` means nothing to PPO).
        query_frequency: Env steps per query (paper: 20).
    """
    return PPORunConfig(
        total_env_steps=cfg.total_env_steps,
        query_frequency=query_frequency,
        seed=cfg.seed,
        eval_episodes=cfg.eval_episodes,
        eval_seed=cfg.eval_seed,
        device=cfg.device,
        eval_every=cfg.eval_every,
        checkpoint_every=cfg.checkpoint_every,
        image_size=cfg.image_size,
    )


def describe(name: str) -> dict[str, Any]:
    """The ``variant`` entry of a PPO run's config.json (what the value network / steering learner observes)."""
    return {"variant": name, "algorithm": "dppo" if name == "dppo" else "ppo", "observes": ["image", "state"]}


def resolved_config(request: dict[str, Any], ppo: Any, cfg: DSRLConfig) -> dict[str, Any]:
    """The JSON config a PPO-variant run is identified by (``app.train.check_run_dir`` compares it on resume).

    Args:
        request: The request's identity entries (``app.train.resolved_config`` builds them).
        ppo: ``PPOConfig`` or ``DPPOSettings``.
        cfg: The run schedule.
    """
    learner = ppo.to_dict() if isinstance(ppo, DPPOSettings) else to_dict(ppo)
    return {
        "request": request,
        "variant": describe(request["variant"]),
        "learner": learner,
        "run": to_dict(run_config(cfg)),
    }


def magnitude(ppo: Any) -> float:
    """The noise space's bound: the PPO policy's action magnitude (DPPO samples its own noise: 1)."""
    return 1.0 if isinstance(ppo, DPPOSettings) else ppo.action_magnitude


def dppo_decoder(decoder: Any, ppo: Any) -> Any:
    """For dppo, the VLA's ``policies.dppo.DPPODecoder`` (checked now, before anything is written); else None.

    LeRobot's own sampler is set to DPPO's ``num_steps``, so evaluations (and the saved
    policy) run the chain being fine-tuned, without its per-step noise.

    Raises:
        UserError: The policy has no denoising chain DPPO supports.
    """
    if not isinstance(ppo, DPPOSettings):
        return None
    from policies.dppo import DPPODecoder

    dppo = DPPODecoder.from_vla(decoder, ppo.dppo)
    dppo.policy.config.num_inference_steps = ppo.dppo.num_steps
    if dppo.policy.config.type == "diffusion":
        dppo.policy.diffusion.num_inference_steps = ppo.dppo.num_steps
    return dppo


def dppo_method(
    env, decoder, noise_space, dppo: Any, ppo: DPPOSettings, spec: ObservationSpec, run: PPORunConfig
) -> OnPolicyMethod:
    """DPPO as an ``OnPolicyMethod``: a ``DPPOLearner`` over ``dppo``'s chain, evaluated by LeRobot's sampler.

    Evaluation (and the base evaluation before any update) decodes i.i.d. Gaussian
    x_0 (``tacex_dsrl.dsrl.evaluate_base``, the same draws every time) with the chain
    training samples from, without its per-step noise (``DPPODecoder.mean_decoder``:
    the frozen snapshot for the early steps, the trained parameters for the last
    ``finetune_steps``). Before any update that is the policy's own LeRobot sampler;
    the saved ``policy/`` runs the trained parameters at every step, which is the
    same policy only when ``finetune_steps == num_steps``.

    Args:
        env: The task env.
        decoder: The VLA (its policy is ``dppo``'s, trained in place).
        noise_space: Gives the sampler's noise shape.
        dppo: ``dppo_decoder``'s result.
        ppo: Rollout size.
        spec: The value network's modalities.
        run: Chunk length, evaluation episodes and seed, device.
    """
    from policies.dppo import ChunkAsNoise, DPPOLearner, collect_dppo_rollout, load_learner, save_learner

    learner = DPPOLearner(dppo.chain, spec, device=run.device)
    chunked = ChunkedEnv(env, ChunkAsNoise(), run.query_frequency)
    sampler = dppo.mean_decoder()
    base = lambda: evaluate_base(  # noqa: E731
        env, sampler, noise_space, run.eval_episodes, run.eval_seed, run.query_frequency
    )
    return OnPolicyMethod(
        learner,
        chunked,
        lambda e, cursor, g: collect_dppo_rollout(e, dppo, learner, spec, ppo.queries_per_rollout, cursor, run.seed, g),
        ppo.queries_per_rollout,
        base,
        base,
        lambda path: save_learner(learner, path),
        lambda path: load_learner(learner, path),
        "cpu",
    )


def spec(env, image_size: int, seed: int) -> ObservationSpec:
    """DSRL-SAC's modalities (image + proprio) at the learner's image size, read off one reset of ``env``."""
    obs, _ = env.reset(seed=episode_seed(seed, 0))  # only the shapes are read
    return ObservationSpec((image_size, image_size, 3), None, int(np.asarray(obs["state"]).shape[0]))


def train(
    env,
    decoder,
    noise_space,
    ppo: Any,
    cfg: DSRLConfig,
    out: Path,
    checkpoint: Path | None,
    progress: bool = True,
    dppo: Any = None,
) -> tuple[Any, RunState]:
    """Runs (or resumes from ``checkpoint``) DSRL-PPO or DPPO in ``out``; returns the learner and the final counters.

    Args:
        env: The task env.
        decoder: The VLA (its instruction set).
        noise_space: Its noise space, bounded by ``magnitude(ppo)``.
        ppo: ``PPOConfig`` (dsrl-ppo) or ``DPPOSettings`` (dppo).
        cfg: The run schedule.
        out: The run directory.
        checkpoint: The verified checkpoint to resume from, or None for a new run.
        progress: Show a progress bar.
        dppo: ``dppo_decoder``'s result (dppo only).
    """
    run = run_config(cfg)
    learner_spec = spec(env, run.image_size, run.seed)
    if isinstance(ppo, DPPOSettings):
        build = lambda: dppo_method(env, decoder, noise_space, dppo, ppo, learner_spec, run)  # noqa: E731
    else:
        build = lambda: ppo_method(env, decoder, noise_space, learner_spec, ppo, run)  # noqa: E731
    method, state = run_on_policy(build, run, out, checkpoint or False, progress)
    return method.learner, state


def save_outputs(learner: Any, noise_space, out: Path, config: dict, state: RunState, dppo: Any = None) -> Path:
    """dsrl-ppo: the steering head (``steering_head/``); dppo: the fine-tuned VLA as a LeRobot policy (``policy/``).

    Args:
        learner: The trained learner.
        noise_space: The noise space.
        out: The run directory.
        config: The run's resolved config.
        state: Final counters.
        dppo: ``dppo_decoder``'s result (dppo only).
    """
    if dppo is not None:
        directory = dppo.save_pretrained(out / DPPO_OUTPUT)
        keep_size_file(config["request"]["policy"], directory)
        return directory
    return save_head(learner, noise_space, out / "steering_head", config, state)


def keep_size_file(source: Any, directory: Path) -> None:
    """Copies a shrunk test π0's size file (``policies.tiny.SIZE_FILE``) into its fine-tuned copy.

    The sizes of ``make-test-policy``'s π0 are no LeRobot config fields; without
    the file, ``tacex-dsrl eval --policy RUN/policy`` would build a full-size π0
    and refuse the saved tensors. Other policies have no such file: nothing happens.

    Args:
        source: The run's ``--policy`` (a local directory or a Hub repo id).
        directory: The fine-tuned policy directory.
    """
    from policies.tiny import SIZE_FILE

    marker = Path(str(source)) / SIZE_FILE
    if marker.is_file():
        shutil.copy2(marker, Path(directory) / SIZE_FILE)


def steering_head(learner: PPOLearner, noise_space, info) -> Any:
    """The learner's encoder and policy as a ``policies.steering_head.SteeringHead`` (see the module docstring).

    Args:
        learner: A DSRL-PPO learner.
        noise_space: Its noise space (``magnitude`` equals the policy's).
        info: The head's ``HeadInfo``.
    """
    from policies.steering_head import SteeringHead

    sac = SACConfig(hidden=tuple(learner.cfg.hidden), action_magnitude=learner.cfg.action_magnitude)
    head = SteeringHead(learner.spec, noise_space, learner.cfg.encoder, sac, info)
    head.encoder.load_state_dict(learner.encoder.state_dict())
    mean, net, a = learner.policy.mean, head.actor.net, learner.action_dim
    last, out_layer = mean[-1], net[-1]
    assert isinstance(last, torch.nn.Linear) and isinstance(out_layer, torch.nn.Linear)
    with torch.no_grad():
        for theirs, ours in zip(mean, net):
            if isinstance(theirs, torch.nn.Linear) and ours is not net[-1]:
                ours.load_state_dict(theirs.state_dict())
        lo, hi = sac.log_std_min, sac.log_std_max
        share = (2 * (learner.policy.log_std.detach().cpu() - lo) / (hi - lo) - 1).clamp(-1 + 1e-6, 1 - 1e-6)
        out_layer.weight.copy_(torch.cat([last.weight.cpu(), torch.zeros(a, last.in_features)]))
        out_layer.bias.copy_(torch.cat([last.bias.cpu(), torch.atanh(share)]))
    return head


def save_head(learner: PPOLearner, noise_space, directory: Path, config: dict, state: RunState) -> Path:
    """Saves a DSRL-PPO learner as a Hub-ready steering head with its model card.

    Args:
        learner: The trained learner.
        noise_space: Its noise space.
        directory: Target directory.
        config: The run's resolved config (for the card).
        state: Final counters (evaluations, env steps).
    """
    from policies.steering_head import HeadInfo

    last = state.evals[-1] if state.evals else {}
    info = HeadInfo(
        base_policy=config["request"]["policy"],
        task=config["request"]["task"],
        weights="0,0,0",
        training_steps=state.env_step,
        success_rate=last.get("success_rate"),
        success_stderr=last.get("success_stderr"),
        episodes=last.get("episodes"),
    )
    return steering_head(learner, noise_space, info).save_pretrained(directory)


def check_request(variant: str, weights: Any, explore_steps: int, default_explore_steps: int) -> None:
    """Refuses what a DSRL-PPO request cannot use, in one sentence.

    Args:
        variant: The variant name (one of ``PPO_VARIANTS``).
        weights: The request's bonus weights (must be None).
        explore_steps: The request's explore-then-exploit steps (must be the default).
        default_explore_steps: That default.
    """
    if weights is not None:
        raise UserError(
            f"--variant {variant} takes no --weights (it has no curiosity bonus); drop --weights, "
            "or use dsrl-tacex / dsrl-maxinfosac for weighted bonuses"
        )
    if explore_steps != default_explore_steps:
        raise UserError(f"--variant {variant} takes no --explore-steps (that is explore-then-exploit's option)")
