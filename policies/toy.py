"""A toy steering problem: a cheap two-passage task and a frozen LeRobot Diffusion (DDIM) policy.

It answers "does DSRL steering raise a frozen, imperfect base policy's success
rate?" in minutes on a CPU, for a learning test and ``benchmarks/dsrl_learning.py``.
It sits in ``policies/`` and not in ``tasks/`` because beside the env it holds
a base policy, its decoder and DSRL variants (tasks know nothing of learning),
and in the package rather than ``tests/`` so the benchmark imports it like
any module instead of editing ``sys.path``.

The task: a point starts below a square block in [-1, 1]^2 and must reach a
goal disc above it, around the block on the left or on the right. One of the
two passages is closed by a wall; which one is drawn per episode and is the
third value of the observed state (``side``: +1 right closed, -1 left closed).

The base policy is LeRobot's ``DiffusionPolicy`` (DDIM, small U-Net) trained
by behaviour cloning on a scripted expert that picks a passage by coin flip
and never looks at ``side`` (it was recorded with both passages open). The
cloned policy is therefore bimodal, and which passage it takes is decided by
its initial noise, so unsteered it succeeds about half the time. A steering
policy that reads ``side`` can choose noise that selects the open passage; a
constant noise (a learner that learned nothing) cannot do better than about
one half, because the closed side is drawn at random.

Everything here is state-only: the learner reads ``state`` (x, y, side), so
``StateOnlyDSRLSAC`` drops DSRL-SAC's image; the env has no camera and its
``request_images`` does nothing.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from policies.dppo import DPPOConfig, DPPODecoder, train_dppo
from policies.dsrl import DSRLSAC
from tacex_dsrl.config import LearnerConfig, SACConfig, TrainConfig
from tacex_dsrl.dsrl import DSRLConfig, evaluate_base, train_dsrl
from tacex_dsrl.learner import SACLearner
from tacex_dsrl.ppo_train import PPORunConfig
from tacex_dsrl.types import Batch, ObservationSpec

START = np.array([0.0, -0.7])
GOAL = np.array([0.0, 0.7])
GOAL_RADIUS = 0.15
BLOCK = 0.25  # the block is |x|, |y| <= BLOCK
WALL = 0.1  # a closed passage is side * x >= BLOCK, |y| <= WALL
STEP = 0.05  # displacement of a unit action
WAYPOINT_X = 0.5  # the expert passes (+-WAYPOINT_X, 0)


class TwoPassageEnv(gym.Env):
    """Point navigation around a block; one of the two side passages is closed.

    Observation ``{"state": [x, y, side]}``; action a 2-D velocity in [-1, 1]^2
    (displacement ``STEP * a``; a move into the block or the wall is refused).
    Reward 1 and termination on reaching the goal disc; truncation after
    ``horizon`` steps.

    With a ``deadline`` the goal must be reached within that many steps: an
    episode still short of it then ends as a failure (terminated, reward 0; the
    task is lost, not cut short, so a learner must not bootstrap past it). In
    the open world that is DPPO's toy (``dppo_experiment``): the passage no
    longer matters, speed does, and an action's speed is what the late
    denoising steps that DPPO fine-tunes control.

    Args:
        horizon: Episode length in steps.
        open_world: Open both passages (how the demonstrations were recorded).
        deadline: Steps within which the goal must be reached, or None (no deadline).
    """

    metadata = {"render_modes": []}
    observation_space = spaces.Dict({"state": spaces.Box(-1.0, 1.0, (3,), np.float32)})
    action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __init__(self, horizon: int = 60, open_world: bool = False, deadline: int | None = None) -> None:
        self.horizon, self.open_world, self.deadline = horizon, open_world, deadline
        self.p, self.side, self.t = START.copy(), 1.0, 0

    def request_images(self) -> None:
        """No camera: nothing to render."""

    def _obs(self) -> dict[str, np.ndarray]:
        return {"state": np.array([*self.p, self.side], np.float32)}

    def blocked(self, p: np.ndarray) -> bool:
        """Whether position p lies in the block or in the closed passage's wall."""
        x, y = p
        in_block = abs(x) <= BLOCK and abs(y) <= BLOCK
        in_wall = not self.open_world and self.side * x >= BLOCK and abs(y) <= WALL
        return in_block or in_wall

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self.p = START + self.np_random.uniform(-0.05, 0.05, 2)
        self.side = float(self.np_random.choice([-1.0, 1.0]))
        self.t = 0
        return self._obs(), {"is_success": False}

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        target = np.clip(self.p + STEP * np.clip(np.asarray(action, np.float64), -1, 1), -1, 1)
        if not self.blocked(target):
            self.p = target
        self.t += 1
        success = bool(np.linalg.norm(self.p - GOAL) < GOAL_RADIUS)
        late = self.deadline is not None and self.t >= self.deadline
        terminated, truncated = success or late, not (success or late) and self.t >= self.horizon
        return self._obs(), float(success), terminated, truncated, {"is_success": success}


def expert_action(p: np.ndarray, mode: float, stage: int) -> tuple[np.ndarray, int]:
    """The scripted expert: to (mode * WAYPOINT_X, 0), then to the goal, at unit speed.

    Args:
        p: Position.
        mode: Passage, -1 left or +1 right.
        stage: 0 heading for the waypoint, 1 heading for the goal.

    Returns:
        (action, next stage).
    """
    waypoint = np.array([mode * WAYPOINT_X, 0.0])
    if stage == 0 and np.linalg.norm(waypoint - p) < STEP:
        stage = 1
    delta = (waypoint if stage == 0 else GOAL) - p
    return _unit(delta), stage


def _unit(delta: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(delta))
    return delta / n if n > 1e-9 else np.zeros_like(delta)


def collect_demos(episodes: int, seed: int = 0, action_noise: float = 0.1) -> list[tuple[np.ndarray, np.ndarray]]:
    """Scripted demonstrations in the open world: a fair coin picks each episode's passage.

    Args:
        episodes: Number of demonstrations.
        seed: RNG seed (reset seeds, coins, action noise).
        action_noise: Std of Gaussian noise added to the expert's action (broadens the visited states).

    Returns:
        Per episode (states (T, 3), actions (T, 2)).
    """
    env, rng = TwoPassageEnv(open_world=True), np.random.default_rng(seed)
    demos = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed * 100_003 + i)
        mode, stage, done = float(rng.choice([-1.0, 1.0])), 0, False
        states, actions = [], []
        while not done:
            a, stage = expert_action(env.p, mode, stage)
            a = np.clip(a + action_noise * rng.standard_normal(2), -1, 1)
            states.append(obs["state"])
            actions.append(a.astype(np.float32))
            obs, _, term, trunc, _ = env.step(a)
            done = term or trunc
        demos.append((np.stack(states), np.stack(actions)))
    return demos


@dataclass(frozen=True)
class BasePolicyConfig:
    """The cloned Diffusion policy and its training budget.

    Args:
        horizon: Predicted actions per chunk (a multiple of 2 ** len(down_dims)).
        n_action_steps: Actions ``decode`` returns (>= the DSRL query frequency).
        down_dims: U-Net stage widths.
        num_train_timesteps: Diffusion steps in training.
        num_inference_steps: DDIM steps at inference.
        demos: Number of scripted demonstrations.
        steps: Behaviour-cloning gradient steps.
        batch_size: Behaviour-cloning minibatch.
        lr: AdamW learning rate.
        prediction_type: ``"epsilon"`` or ``"sample"`` (the U-Net predicts the clean chunk).
        action_noise: Std of the Gaussian noise on the expert's demonstrated actions.
        seed: Seed of the demos and of the policy's initialization.
    """

    horizon: int = 16
    n_action_steps: int = 10
    down_dims: tuple[int, ...] = (16, 32)
    num_train_timesteps: int = 50
    num_inference_steps: int = 5
    demos: int = 100
    steps: int = 300  # with "sample" prediction, 300 steps reach 100 % in the open world (epsilon needs ~1500)
    batch_size: int = 128
    lr: float = 3e-3
    prediction_type: str = "sample"
    action_noise: float = 0.1
    seed: int = 0


def _features():
    from lerobot.configs import FeatureType, PolicyFeature

    inputs = {
        "observation.state": PolicyFeature(FeatureType.STATE, (2,)),
        "observation.environment_state": PolicyFeature(FeatureType.ENV, (1,)),
    }
    return inputs, {"action": PolicyFeature(FeatureType.ACTION, (2,))}


def _chunks(demos, horizon: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(states (N, 3), action chunks (N, horizon, 2), pad mask (N, horizon)); chunks pad with the last action."""
    states, chunks, pads = [], [], []
    for s, a in demos:
        t = len(a)
        idx = np.arange(horizon)[None] + np.arange(t)[:, None]
        pads.append(idx >= t)
        chunks.append(a[np.minimum(idx, t - 1)])
        states.append(s)
    return np.concatenate(states), np.concatenate(chunks), np.concatenate(pads)


def train_base_policy(directory: Path, cfg: BasePolicyConfig = BasePolicyConfig()) -> tuple[Path, dict]:
    """Clones the scripted expert into a LeRobot DiffusionPolicy (DDIM) and saves it like a checkpoint.

    Args:
        directory: Output directory (policy + processors).
        cfg: Sizes and budget.

    Returns:
        (directory, {"final_loss", "wall_s", "samples"}).
    """
    from lerobot.policies.diffusion import DiffusionConfig, DiffusionPolicy
    from lerobot.policies.diffusion.processor_diffusion import make_diffusion_pre_post_processors

    start = time.perf_counter()
    states, chunks, pads = _chunks(collect_demos(cfg.demos, cfg.seed, cfg.action_noise), cfg.horizon)
    inputs, outputs = _features()
    pcfg = DiffusionConfig(
        input_features=inputs,
        output_features=outputs,
        n_obs_steps=1,
        horizon=cfg.horizon,
        n_action_steps=cfg.n_action_steps,
        noise_scheduler_type="DDIM",
        num_train_timesteps=cfg.num_train_timesteps,
        num_inference_steps=cfg.num_inference_steps,
        down_dims=cfg.down_dims,
        kernel_size=3,
        n_groups=8,
        diffusion_step_embed_dim=32,
        prediction_type=cfg.prediction_type,
        device="cpu",
    )
    torch.manual_seed(cfg.seed)
    policy = DiffusionPolicy(pcfg)
    stats = {
        "observation.state": _minmax(states[:, :2]),
        "observation.environment_state": {"min": torch.full((1,), -1.0), "max": torch.full((1,), 1.0)},
        "action": _minmax(chunks.reshape(-1, 2)),
    }
    pre, post = make_diffusion_pre_post_processors(pcfg, dataset_stats=stats)
    data = pre(
        {
            "observation.state": torch.as_tensor(states[:, :2]),
            "observation.environment_state": torch.as_tensor(states[:, 2:]),
            "action": torch.as_tensor(chunks),
        }
    )
    obs_s, obs_e = data["observation.state"][:, None], data["observation.environment_state"][:, None]
    act, pad = data["action"], torch.as_tensor(pads)
    opt = torch.optim.AdamW(policy.parameters(), lr=cfg.lr, weight_decay=1e-6)
    gen = torch.Generator().manual_seed(cfg.seed)
    policy.train()
    losses = []
    for step in range(cfg.steps):
        i = torch.randint(len(act), (cfg.batch_size,), generator=gen)
        loss, _ = policy.forward(
            {
                "observation.state": obs_s[i],
                "observation.environment_state": obs_e[i],
                "action": act[i],
                "action_is_pad": pad[i],
            }
        )
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        for group in opt.param_groups:  # cosine decay to 10 %
            group["lr"] = cfg.lr * (0.55 + 0.45 * math.cos(math.pi * (step + 1) / cfg.steps))
        losses.append(loss.item())
    policy.eval()
    directory.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(directory)
    pre.save_pretrained(directory)
    post.save_pretrained(directory)
    return directory, {
        "final_loss": float(np.mean(losses[-100:])),
        "wall_s": time.perf_counter() - start,
        "samples": len(act),
    }


def _minmax(x: np.ndarray) -> dict[str, torch.Tensor]:
    t = torch.as_tensor(x, dtype=torch.float32)
    return {"min": t.min(0).values, "max": t.max(0).values}


class StateDiffusionDecoder:
    """A frozen state-only LeRobot Diffusion (DDIM) policy as ``decode(observation, noise)``.

    ``state[:2]`` (position) feeds ``observation.state`` and ``state[2:]``
    (closed side) ``observation.environment_state``.

    Args:
        policy: A loaded ``DiffusionPolicy`` with the DDIM scheduler.
        preprocessor: Its saved pre-processor (normalization).
        postprocessor: Its saved post-processor (unnormalization).
    """

    def __init__(self, policy: Any, preprocessor: Any, postprocessor: Any) -> None:
        if policy.config.noise_scheduler_type != "DDIM":
            raise ValueError(f"steering needs a DDIM Diffusion policy; got {policy.config.noise_scheduler_type}")
        policy.eval()
        policy.requires_grad_(False)
        self.policy, self.preprocessor, self.postprocessor = policy, preprocessor, postprocessor

    @property
    def noise_shape(self) -> tuple[int, int]:
        """(horizon, action_dim)."""
        return (self.policy.config.horizon, self.policy.config.action_feature.shape[0])

    @torch.no_grad()
    def decode(self, observation: Mapping[str, Any], noise: torch.Tensor) -> torch.Tensor:
        """Actions (B, n_action_steps, 2) from initial noise (B, horizon, 2).

        Args:
            observation: ``{"state": (3,) or (B, 3)}``.
            noise: Initial DDIM noise.
        """
        self.policy.reset()
        actions = self.policy.predict_action_chunk(self.preprocess(observation), noise=noise.to(torch.float32))
        return self.postprocessor(actions).float()

    def preprocess(self, observation: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """The policy's normalized input batch (B, 1, ...) from ``{"state": (3,) or (B, 3)}``."""
        state = torch.as_tensor(np.asarray(observation["state"]), dtype=torch.float32)
        state = state[None] if state.ndim == 1 else state
        batch = self.preprocessor({"observation.state": state[:, :2], "observation.environment_state": state[:, 2:]})
        return {k: v[:, None] for k, v in batch.items() if k.startswith("observation.")}


def load_base_policy(directory: Path) -> StateDiffusionDecoder:
    """Loads a policy saved by ``train_base_policy`` as a frozen decoder."""
    from lerobot.policies.diffusion import DiffusionPolicy
    from lerobot.policies.factory import make_pre_post_processors

    policy = DiffusionPolicy.from_pretrained(directory)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(directory))
    return StateDiffusionDecoder(policy, pre, post)


@dataclass(frozen=True)
class StateOnlyDSRLSAC(DSRLSAC):
    """DSRL-SAC whose learner reads only the low-dimensional state (no image)."""

    name = "dsrl-sac-state"

    def spec(self, image_size: int, state_dim: int, tactile_shape: tuple[int, int, int] | None) -> ObservationSpec:
        return ObservationSpec(state_dim=state_dim)


class _IgnoringLearner(SACLearner):
    def update(self, batch: Batch, bonus: bool = True) -> dict[str, float]:
        self.num_updates += 1
        return {}


@dataclass(frozen=True)
class IgnoringUpdatesDSRLSAC(StateOnlyDSRLSAC):
    """A negative control: the same loop and learner, but gradient steps change nothing."""

    name = "dsrl-sac-state-ignoring-updates"

    def make_learner(self, spec: ObservationSpec, action_dim: int, cfg: LearnerConfig, device: str) -> SACLearner:
        return _IgnoringLearner(spec, action_dim, cfg, device)


# CPU-sized steering learner: small MLPs, UTD 4, larger learning rates than the paper's VLA setting, and
# alpha starting at 0.1 (the sparse reward is at most 1, so alpha = 1 would drown it in entropy).
STEERING = LearnerConfig(
    sac=SACConfig(actor_lr=1e-3, critic_lr=1e-3, temperature_lr=1e-3, init_temperature=0.1, hidden=(64, 64)),
    train=TrainConfig(batch_size=64, discount=0.99, utd=4, warmup_steps=300, query_frequency=10),
)
# Not DSRLConfig's default 1_000_000: with run seed 1, train_dsrl's training episodes reset with
# 1_000_003 + k, i.e. the default evaluation seeds; this one is far from every run seed's range.
EVAL_SEED = 10**12


def steering_experiment(
    run_dir: Path,
    seed: int = 0,
    episodes: int = 50,
    env_steps: int = 2000,
    base_cfg: BasePolicyConfig = BasePolicyConfig(),
    learner_cfg: LearnerConfig = STEERING,
    variant: DSRLSAC | None = None,
) -> dict:
    """Trains the base policy, measures it unsteered, trains DSRL-SAC on it, measures it steered.

    All success rates are over the same ``episodes`` reset seeds (``EVAL_SEED + i``).

    Args:
        run_dir: Scratch directory (base policy checkpoint, DSRL run).
        seed: Seed of the demos, the base policy, the steering run and the base policy's noise.
        episodes: Evaluation episodes.
        env_steps: DSRL training budget in env steps.
        base_cfg: Base policy sizes and budget (its seed is replaced by ``seed``).
        learner_cfg: Steering learner configuration.
        variant: Steering method (default ``StateOnlyDSRLSAC()``).

    Returns:
        base / untrained / steered success dicts, env steps, gradient steps, wall times.
    """
    from policies.noise import NoiseSpace

    run_dir = Path(run_dir)
    _, bc = train_base_policy(run_dir / "base", dataclasses.replace(base_cfg, seed=seed))
    decoder = load_base_policy(run_dir / "base")
    env = TwoPassageEnv()
    noise_space = NoiseSpace("tiled", *decoder.noise_shape, magnitude=1.0)
    cfg = DSRLConfig(
        total_env_steps=env_steps,
        eval_every=10**9,
        eval_episodes=episodes,
        checkpoint_every=10**9,
        replay_capacity=10_000,
        seed=seed,
        eval_seed=EVAL_SEED,
    )
    start = time.perf_counter()
    _, state = train_dsrl(
        env, decoder, noise_space, variant or StateOnlyDSRLSAC(), learner_cfg, cfg, run_dir / "dsrl", progress=False
    )
    return {
        "seed": seed,
        "base": state.base,
        "untrained": state.evals[0],
        "steered": state.evals[-1],
        "env_steps": state.env_step,
        "episodes_trained": state.episode,
        "gradient_steps": state.updates,
        "bc_steps": base_cfg.steps,
        "bc_loss": bc["final_loss"],
        "bc_wall_s": bc["wall_s"],
        "dsrl_wall_s": time.perf_counter() - start,
    }


# DPPO's toy: the open world with a deadline. The base policy needs 32 +- 2 steps to the goal (seeds 0 and 1, 200
# episodes each), so 31 leaves it about 40 % success, and a faster policy can do far better (by geometry, the way
# round the block's corner at full diagonal speed is about 25 steps).
DPPO_DEADLINE = 31


def dppo_env() -> TwoPassageEnv:
    """DPPO's toy task: both passages open, the goal within ``DPPO_DEADLINE`` steps."""
    return TwoPassageEnv(open_world=True, deadline=DPPO_DEADLINE)


def dppo_toy_config(**overrides: Any) -> DPPOConfig:
    """DPPO sized for the toy on a CPU (as ``STEERING`` is for SAC): the issue's chain (10 steps, the last 5
    fine-tuned, sigma 0.1, the U-Net's output projection), with a larger actor learning rate and ratio clip
    than the π0 settings (3e-4 and 0.05 against 5e-5 and 1e-2) and a small value MLP. At 1e-3 the first
    updates, made while the value net is still untrained, knocked seed 0's rollout success from 0.42 to 0.17 on
    one CPU and it ended below its base (0.36 against 0.43) where another CPU's float rounding had given 0.82;
    at 3e-4 it rose steadily (0.48 -> 0.74 over the first 20 updates) on the CPU where 1e-3 failed."""
    return DPPOConfig(**{"actor_lr": 3e-4, "clip": 0.05, "hidden": (64, 64), **overrides})


def dppo_experiment(
    run_dir: Path,
    seed: int = 0,
    episodes: int = 100,
    env_steps: int = 30_000,
    queries_per_rollout: int = 64,
    base_cfg: BasePolicyConfig = BasePolicyConfig(),
    dppo_cfg: DPPOConfig | None = None,
) -> dict:
    """Trains the base policy, measures it, fine-tunes it with DPPO on ``dppo_env``, measures it again.

    Both measurements are the app's DPPO evaluation (``tacex_dsrl.dsrl.evaluate_base`` on
    ``DPPODecoder.mean_decoder``: Gaussian x_0, no per-step noise, the same draws and reset seeds
    ``EVAL_SEED + i``); before any update that sampler is the base policy's own LeRobot sampler.

    Args:
        run_dir: Scratch directory (the base policy checkpoint).
        seed: Seed of the demos, the base policy and the DPPO run.
        episodes: Evaluation episodes.
        env_steps: DPPO training budget in env steps.
        queries_per_rollout: Chunk transitions per DPPO update.
        base_cfg: Base policy sizes and budget (its seed is replaced by ``seed``).
        dppo_cfg: DPPO settings (default ``dppo_toy_config()``).

    Returns:
        base / tuned success dicts, env steps, updates, wall times.
    """
    run_dir = Path(run_dir)
    _, bc = train_base_policy(run_dir / "base", dataclasses.replace(base_cfg, seed=seed))
    dppo = DPPODecoder.from_vla(load_base_policy(run_dir / "base"), dppo_cfg or dppo_toy_config())
    sampler, env, chunk = dppo.mean_decoder(), dppo_env(), STEERING.train.query_frequency

    def measure() -> dict:
        return evaluate_base(env, sampler, sampler, episodes, EVAL_SEED, chunk)  # the sampler has the noise shape

    base = measure()
    start = time.perf_counter()
    run = PPORunConfig(total_env_steps=env_steps, query_frequency=chunk, seed=seed)
    _, history = train_dppo(env, dppo, ObservationSpec(state_dim=3), run, queries_per_rollout)
    return {
        "seed": seed,
        "base": base,
        "tuned": measure(),
        "env_steps": history[-1]["env_step"],
        "updates": len(history),
        "bc_wall_s": bc["wall_s"],
        "dppo_wall_s": time.perf_counter() - start,
    }
