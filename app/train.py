"""``tacex-dsrl train`` as one Python call: DSRL on a tactile LIBERO task, end to end.

Validates everything (task, weights, variant, run directory, a resumed run's
config) before anything is written, loads the frozen VLA and the task, runs
``tacex_dsrl.dsrl.train_dsrl``, and writes the run outputs:

* ``config.json``: the resolved configuration;
* ``metrics.jsonl``: evaluation (success rate against env steps) and episode records;
* ``tensorboard/``: TensorBoard events;
* ``checkpoints/``: the latest and the previous checkpoint (safetensors: networks,
  optimizers, alpha/lambda, replay buffer, RNG states; JSON counters and each file's
  size and SHA-256), ``latest.json`` pointing at the latest;
* ``steering_head/``: the final steering head in the Hub-ready format;
* ``summary.json``: final return, normalized AUC, final success rate; with
  ``--max-contact-force``, ``safety``: the cap's ``tasks.safety.ForceCap.stats``
  (per-episode peak force, violations, interventions) over this session's
  episodes, evaluation episodes included (they run on the same env).

``--tactile-noise`` and ``--max-contact-force`` are part of the run's identity
(``config.json``'s ``request``), so resuming with another spec or cap is refused.

``DSRLConfig.num_envs`` N > 1 (``--num-envs``, SAC-family variants) builds the
task in N worker processes (``app.evaluate.open_pool``) that feed the one
replay buffer in episode rounds; N is part of the run's identity (a run written
before the field existed resumes as N = 1).

``--variant dsrl-ppo`` and ``--variant dppo`` (``app.ppo.PPO_VARIANTS``) run PPO
over the noise space, or DPPO through the VLA's denoising chain, instead
(``app.ppo``, ``tacex_dsrl.ppo_train.run_on_policy``) into the same layout: their
checkpoints hold the learner and optimizer state, every RNG and the counters, at
rollout ends; ``config.json``'s ``learner`` is their settings; dppo writes the
fine-tuned VLA as a LeRobot policy directory ``policy/`` in place of ``steering_head/``.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app import ppo
from app.evaluate import check_robustness, decoder_image_size, open_pool, pool_safety, resolve_device, robust_env
from policies.dsrl import EXPLORE_STEPS, VARIANTS, make_variant
from policies.noise import KINDS as NOISE_KINDS
from tacex_dsrl.checkpoint import atomic_write
from tacex_dsrl.config import REMOVED_FIELDS, LearnerConfig, to_dict
from tacex_dsrl.dsrl import DSRLConfig, RunDir, run_summary, train_dsrl
from tacex_dsrl.errors import UserError, user_input
from tacex_dsrl.ppo import PPOConfig
from tacex_dsrl.weights import ModalityWeights

DEFAULT_POLICY = "lerobot/pi0_libero_finetuned"  # LeRobot's π0 fine-tuned on LIBERO


@dataclass(frozen=True)
class TrainRequest:
    """One training run as the CLI describes it.

    Args:
        task: ``"libero_90/58"`` or a bare id.
        variant: A name from ``policies.dsrl.VARIANTS`` or ``app.ppo.PPO_VARIANTS``.
        weights: Bonus weights for the MaxInfoSAC family (None: the variant's default).
        policy: The frozen VLA, Hub repo id or local directory.
        out: Run directory (None: `default_run_dir`).
        resume: Continue the run in ``out`` from its latest checkpoint.
        noise: ``"tiled"`` or ``"full"``.
        tokenizer: Local tokenizer directory for the VLA (offline use).
        explore_steps: Explore-then-exploit: env steps without task reward.
        max_episode_steps: Episode truncation (None: the task's 400).

    Raises:
        UserError: An unknown variant or noise space, weights that are not ``ModalityWeights``,
            or a negative step count.
    """

    task: str = "libero_90/58"
    variant: str = "dsrl-tacex"
    weights: ModalityWeights | None = None
    policy: str = DEFAULT_POLICY
    out: str | None = None
    resume: bool = False
    noise: str = "tiled"
    tokenizer: str | None = None
    explore_steps: int = EXPLORE_STEPS
    max_episode_steps: int | None = None
    tactile_noise: str | None = None
    max_contact_force: float | None = None

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS and self.variant not in ppo.PPO_VARIANTS:
            raise UserError(f"unknown variant {self.variant!r}; accepted: {', '.join([*VARIANTS, *ppo.PPO_VARIANTS])}")
        if self.variant in ppo.PPO_VARIANTS:
            ppo.check_request(self.variant, self.weights, self.explore_steps, EXPLORE_STEPS)
        if self.noise not in NOISE_KINDS:
            raise UserError(f"unknown noise space {self.noise!r}; accepted: {', '.join(NOISE_KINDS)}")
        if self.weights is not None and not isinstance(self.weights, ModalityWeights):
            raise UserError(f"weights must be ModalityWeights (tacex_dsrl.weights.parse_weights), got {self.weights!r}")
        if not isinstance(self.explore_steps, int) or self.explore_steps < 0:
            raise UserError(f"--explore-steps must be an integer >= 0, got {self.explore_steps!r}")
        if self.max_episode_steps is not None and self.max_episode_steps < 1:
            raise UserError(f"--max-episode-steps must be >= 1, got {self.max_episode_steps}")
        if self.resume and self.out is None:
            raise UserError("a resumed run needs its run directory (--resume DIR)")
        check_robustness(self.tactile_noise, self.max_contact_force)


def default_run_dir(req: TrainRequest, seed: int) -> Path:
    """``runs/<variant>-libero_90-<id>-seed<S>``, where a request without ``out`` writes.

    Args:
        req: The request.
        seed: The run seed.
    """
    return Path("runs") / f"{req.variant}-libero_90-{str(req.task).strip().rpartition('/')[2]}-seed{seed}"


def run_dir(req: TrainRequest, cfg: DSRLConfig) -> Path:
    """The run directory of a request: ``req.out``, else `default_run_dir`.

    Args:
        req: The request.
        cfg: Run schedule (its seed names the default directory).
    """
    return Path(req.out) if req.out is not None else default_run_dir(req, cfg.seed)


def resolved_config(req: TrainRequest, learner_cfg: LearnerConfig | PPOConfig, cfg: DSRLConfig) -> dict[str, Any]:
    """The JSON config a run is identified by (``--resume`` must match it).

    Args:
        req: The request (``resume`` and ``out`` are not part of the identity).
        learner_cfg: Learner configuration (a ``PPOConfig`` for a PPO variant; the default
            ``LearnerConfig`` stands for ``PPOConfig()`` there).
        cfg: Run schedule.
    """
    import tasks

    request = {f.name: getattr(req, f.name) for f in dataclasses.fields(req) if f.name not in ("out", "resume")}
    request["weights"] = None if req.weights is None else str(req.weights)
    request["task"] = f"libero_90/{tasks.parse_task_name(req.task)}"
    request["tactile_noise"], request["max_contact_force"] = check_robustness(req.tactile_noise, req.max_contact_force)
    if req.variant in ppo.PPO_VARIANTS:
        return ppo.resolved_config(request, ppo.ppo_config(learner_cfg, req.variant), cfg)
    variant = make_variant(req.variant, req.weights, explore_steps=req.explore_steps)
    return {"request": request, "variant": variant.describe(), "learner": to_dict(learner_cfg), "run": to_dict(cfg)}


def check_run_dir(out: Path, config: dict[str, Any], resume: bool) -> Path | None:
    """Refuses to overwrite a run, or to resume one written with another config or a broken checkpoint.

    A resumed run may ask for more ``total_env_steps`` than it was written with (it is
    extended); fewer, or any other change, is refused.

    Args:
        out: Run directory.
        config: The resolved config of this request.
        resume: Whether the request resumes.

    Returns:
        The verified checkpoint to resume from (None without ``resume``); a warning
        names any newer one that failed its check.

    Raises:
        UserError: One sentence naming the problem and what to do.
    """
    saved = out / "config.json"
    if not resume:
        if out.exists() and any(out.iterdir()):
            raise UserError(
                f"run directory {str(out)!r} is not empty; pass --resume {out} to continue it, or a new --out"
            )
        return None
    if not saved.is_file():
        raise UserError(f"--resume {str(out)!r} holds no run (no config.json); start it without --resume")
    try:
        theirs = json.loads(saved.read_text())
    except ValueError:
        raise UserError(
            f"--resume {str(out)!r}: its config.json is not valid JSON; restore it or start a new --out"
        ) from None
    ours = json.loads(json.dumps(config))
    diffs = sorted(_diff(_with_added_fields(_without_removed_fields(theirs), ours), _without_removed_fields(ours)))
    steps, saved_steps = ours["run"]["total_env_steps"], (theirs.get("run") or {}).get("total_env_steps")
    if "run.total_env_steps" in diffs and isinstance(saved_steps, int) and steps > saved_steps:
        diffs.remove("run.total_env_steps")  # extending the run
    if diffs == ["run.total_env_steps"]:
        raise UserError(
            f"--resume {str(out)!r} was written for {saved_steps} env steps and --steps {steps} is fewer; "
            f"a resumed run can be extended (--steps {saved_steps} or more) but not shortened"
        )
    if diffs:
        raise UserError(
            f"--resume {str(out)!r} was written with another config (differs in {', '.join(diffs[:4])}); "
            "resume with the same options or start a new --out"
        )
    # a corrupted checkpoint is refused now, not after the VLA has loaded; train_dsrl resumes from this one
    checkpoint = RunDir(out).resume_point(warn=True)
    if checkpoint is None:
        raise UserError(f"--resume {str(out)!r} has no checkpoint yet; start it again without --resume in a new --out")
    return checkpoint


def _without_removed_fields(config: Any) -> Any:
    """A saved config without the learner fields that no longer exist (``REMOVED_FIELDS``), so old runs resume."""
    learner = config.get("learner") if isinstance(config, dict) else None
    if not isinstance(learner, dict) or not isinstance(learner.get("encoder"), dict):
        return config
    encoder = {k: v for k, v in learner["encoder"].items() if k not in REMOVED_FIELDS["EncoderConfig"]}
    return {**config, "learner": {**learner, "encoder": encoder}}


def _with_added_fields(config: Any, ours: dict[str, Any]) -> Any:
    """A saved config with the run fields added since it was written at their defaults (``num_envs``: 1)."""
    run = config.get("run") if isinstance(config, dict) else None
    if not isinstance(run, dict) or "num_envs" in run or "num_envs" not in (ours.get("run") or {}):
        return config
    return {**config, "run": {**run, "num_envs": DSRLConfig.num_envs}}


def _diff(a: Any, b: Any, prefix: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        keys = set(a) | set(b)
        return [d for k in keys for d in _diff(a.get(k), b.get(k), f"{prefix}{k}.")]
    return [] if a == b else [prefix.rstrip(".")]


def train(
    req: TrainRequest,
    learner_cfg: LearnerConfig | PPOConfig = LearnerConfig(),
    cfg: DSRLConfig = DSRLConfig(),
    progress: bool = True,
) -> dict:
    """Runs (or resumes) a DSRL training run; returns its summary.

    Args:
        req: Task, variant, weights, policy, run directory.
        learner_cfg: Learner configuration (paper defaults; its dataclasses validate the schedule); for a
            PPO variant a ``PPOConfig`` (the default ``LearnerConfig`` means ``PPOConfig()``).
        cfg: Run schedule (steps, evaluation, seed, device).
        progress: Show a progress bar.

    Raises:
        UserError: Bad task, weights, variant, device, policy, run directory, resumed config or checkpoint.
        FileNotFoundError: The policy cannot be found or downloaded.
        tacex_dsrl.dsrl.TrainingDiverged: A loss became NaN or Inf.
    """
    import tasks
    from policies.vla import load_decoder

    out = run_dir(req, cfg)
    is_ppo = req.variant in ppo.PPO_VARIANTS
    if is_ppo and cfg.num_envs > 1:
        raise UserError(
            f"--num-envs {cfg.num_envs} runs the SAC-family variants; {req.variant} collects its on-policy "
            "rollouts in one env, so pass --num-envs 1"
        )
    with user_input():  # everything the request names is checked here, before anything is written
        cfg = dataclasses.replace(cfg, device=resolve_device(cfg.device))
        config = resolved_config(req, learner_cfg, cfg)
        checkpoint = check_run_dir(out, config, req.resume)
        settings: Any = ppo.ppo_config(learner_cfg, req.variant) if is_ppo else None  # PPOConfig / DPPOSettings
        if settings is not None:
            magnitude = ppo.magnitude(settings)
        else:
            assert isinstance(learner_cfg, LearnerConfig)  # the TrainRequest's variant is a SAC one
            sac_cfg = learner_cfg
            variant = make_variant(req.variant, req.weights, explore_steps=req.explore_steps)
            magnitude = sac_cfg.sac.action_magnitude
        decoder = load_decoder(req.policy, device=cfg.device, tokenizer=req.tokenizer)
        noise_space = decoder.noise_space(req.noise, magnitude)
        dppo = ppo.dppo_decoder(decoder, settings) if is_ppo else None  # dppo: its denoising chain, checked now
        if cfg.num_envs > 1:
            env, force_cap = _open_pool(config, decoder, cfg, req.max_episode_steps), None
        else:
            kwargs = {} if req.max_episode_steps is None else {"max_episode_steps": req.max_episode_steps}
            env = tasks.make_env(
                config["request"]["task"], tactile=True, image_size=decoder_image_size(decoder), seed=cfg.seed, **kwargs
            )
            try:
                env, force_cap = robust_env(
                    env, config["request"]["tactile_noise"], config["request"]["max_contact_force"], cfg.seed
                )
            except Exception:
                env.close()
                raise
    if cfg.num_envs > 1:
        decoder.instruction = env.call("get_attr", [("task_description",)], indices=[0])[0]
    else:
        decoder.instruction = env.unwrapped.task_description
    out.mkdir(parents=True, exist_ok=True)
    if not req.resume or json.loads((out / "config.json").read_text()) != json.loads(json.dumps(config)):
        atomic_write(out / "config.json", lambda tmp: Path(tmp).write_text(json.dumps(config, indent=2)))
    try:
        if is_ppo:
            learner, state = ppo.train(env, decoder, noise_space, settings, cfg, out, checkpoint, progress, dppo)
        else:
            learner, state = train_dsrl(
                env, decoder, noise_space, variant, sac_cfg, cfg, out, checkpoint or False, progress
            )
        safety = pool_safety(env) if cfg.num_envs > 1 and config["request"]["max_contact_force"] else None
    finally:
        env.close()
    summary = run_summary(state, cfg.total_env_steps)
    if force_cap is not None:
        summary["safety"] = force_cap.stats()
    elif safety is not None:
        summary["safety"] = safety
    if is_ppo:
        ppo.save_outputs(learner, noise_space, out, config, state, dppo)
    else:
        save_head(learner, noise_space, sac_cfg, out / "steering_head", config, state)
    atomic_write(out / "summary.json", lambda tmp: Path(tmp).write_text(json.dumps(summary, indent=2)))
    return summary


def _open_pool(config: dict[str, Any], decoder, cfg: DSRLConfig, max_episode_steps: int | None):
    """The ``cfg.num_envs`` training envs in worker processes, built as the one-env run builds its env."""
    request = config["request"]
    return open_pool(
        cfg.num_envs,
        task=request["task"],
        image_size=decoder_image_size(decoder),
        max_episode_steps=max_episode_steps,
        tactile_noise=request["tactile_noise"],
        max_contact_force=request["max_contact_force"],
        seed=cfg.seed,
    )


def save_head(learner, noise_space, learner_cfg: LearnerConfig, directory: Path, config: dict, state) -> Path:
    """Saves the learner's encoder + actor as a Hub-ready steering head.

    Args:
        learner: The trained learner.
        noise_space: Its noise action space.
        learner_cfg: Learner configuration (encoder and actor sizes).
        directory: Target directory.
        config: The run's resolved config (for the model card).
        state: Final run counters (evaluations, env steps).
    """
    from policies.steering_head import HeadInfo, SteeringHead

    last = state.evals[-1] if state.evals else {}
    info = HeadInfo(
        base_policy=config["request"]["policy"],
        task=config["request"]["task"],
        weights=config["variant"].get("weights", "0,0,0"),
        training_steps=state.env_step,
        success_rate=last.get("success_rate"),
        success_stderr=last.get("success_stderr"),
        episodes=last.get("episodes"),
    )
    head = SteeringHead(learner.spec, noise_space, learner_cfg.encoder, learner_cfg.sac, info)
    head.encoder.load_state_dict(learner.encoder.state_dict())
    head.actor.load_state_dict(learner.actor.state_dict())
    return head.save_pretrained(directory)
