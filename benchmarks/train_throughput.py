"""DSRL training throughput on task 58 with a small π0: DSRL-TacEx, DSRL-PPO and DPPO against DSRL-SAC, same run.

Every variant runs on the same env and frozen decoder (DPPO on a fresh copy of
the same π0, since it trains the policy in place) with the same chunk length.
The figures are env steps per second of wall time (everything: decode,
physics, rendering on query, updates) and the update cost:

- DSRL-SAC / DSRL-TacEx (``tacex_dsrl.dsrl.train_dsrl``): gradient steps per
  second of update time (one gradient step per update call);
- DSRL-PPO / DPPO (``tacex_dsrl.ppo_train.collect_rollout`` /
  ``policies.dppo.collect_dppo_rollout``, then the learner's ``update``): one
  update per rollout, made of ``epochs x minibatches`` gradient steps; printed
  as the time of one update and as minibatch gradient steps per second.

Ratios are against DSRL-SAC: env steps/s, and gradient steps/s of update time.
For DPPO also its memory per update on the shrunk π0: on CUDA the peak
allocated during the update (``torch.cuda.max_memory_allocated``); on every
device the bytes autograd saves for backward per minibatch step (an upper
bound of the activation memory: a tensor saved by two ops counts twice).

The small π0 is ``policies.tiny``'s shrunk, random-weight one (no download).
Learner sizes are the paper's unless ``--batch-size``/``--utd`` (SAC) or
``--rollout-queries`` (PPO, DPPO) are given; keep ``--steps`` a multiple of
``--rollout-queries * 20`` so each PPO variant runs whole rollouts.

Usage: python benchmarks/train_throughput.py [--steps 160] [--batch-size 256] [--utd 20] [--rollout-queries 4]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any

import torch

from policies import tiny as pf

QUERY_FREQUENCY = 20  # every variant's chunk length (TrainConfig's and PPORunConfig's default)


class TimedVariant:
    """Wraps a variant so that its learner's update time is measured."""

    def __init__(self, inner):
        self.inner, self.update_seconds, self.name = inner, 0.0, inner.name

    def __getattr__(self, item):
        return getattr(self.inner, item)

    def make_learner(self, spec, action_dim, cfg, device):
        learner = self.inner.make_learner(spec, action_dim, cfg, device)
        update = learner.update

        def timed(batch, **kwargs):
            t0 = time.perf_counter()
            info = update(batch, **kwargs)
            self.update_seconds += time.perf_counter() - t0
            return info

        learner.update = timed
        return learner


@dataclasses.dataclass
class OnPolicyFigures:
    """What ``run_on_policy_rollouts`` measured.

    Args:
        env_steps: Env steps collected.
        wall_s: Wall time of collection and updates.
        updates: Updates (one per rollout).
        gradient_steps: Minibatch gradient steps over all updates.
        update_s: Time spent in ``update``.
        saved_bytes: Bytes autograd saved for backward over all updates.
        cuda_peak_bytes: Peak CUDA memory allocated during an update (0 on CPU).
    """

    env_steps: int
    wall_s: float
    updates: int
    gradient_steps: int
    update_s: float
    saved_bytes: int
    cuda_peak_bytes: int


def run_on_policy_rollouts(
    collect: Callable[[Any, torch.Generator], tuple[Any, Any, list]],
    update: Callable[[Any, torch.Generator], dict],
    cursor: Any,
    steps: int,
) -> OnPolicyFigures:
    """Collects rollouts and updates on each until ``steps`` env steps, timing the updates and their memory.

    Args:
        collect: (cursor, draw generator) -> (rollout, cursor, finished episodes).
        update: (rollout, minibatch-order generator) -> update info (with ``ppo/minibatch_steps``).
        cursor: The first rollout's ``tacex_dsrl.ppo_train.Cursor``.
        steps: Env step budget.
    """
    draws, order = torch.Generator().manual_seed(0), torch.Generator().manual_seed(1)
    saved = [0]

    def pack(t: torch.Tensor) -> torch.Tensor:
        saved[0] += t.numel() * t.element_size()
        return t

    updates = gradient_steps = peak = 0
    update_s = 0.0
    t0 = time.perf_counter()
    while cursor.env_step < steps:
        rollout, cursor, _ = collect(cursor, draws)
        if torch.cuda.is_available():
            torch.cuda.synchronize()
            torch.cuda.reset_peak_memory_stats()
        u0 = time.perf_counter()
        with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
            info = update(rollout, order)
        if torch.cuda.is_available():
            torch.cuda.synchronize()
            peak = max(peak, torch.cuda.max_memory_allocated())
        update_s += time.perf_counter() - u0
        updates += 1
        gradient_steps += int(info["ppo/minibatch_steps"])
    return OnPolicyFigures(cursor.env_step, time.perf_counter() - t0, updates, gradient_steps, update_s, saved[0], peak)


def ppo_figures(env, decoder, steps: int, queries: int, device: str) -> OnPolicyFigures:
    """DSRL-PPO (the paper's settings but ``queries`` per rollout) over the decoder's tiled noise space."""
    from app.ppo import spec as ppo_spec
    from tacex_dsrl.ppo import PPOConfig, PPOLearner
    from tacex_dsrl.ppo_train import collect_rollout, reset
    from tacex_dsrl.rollout import ChunkedEnv, steering_noise

    noise_space = decoder.noise_space("tiled")
    spec = ppo_spec(env, 64, 0)
    cfg = PPOConfig(queries_per_rollout=queries, minibatches=min(4, queries))
    torch.manual_seed(0)
    learner = PPOLearner(spec, noise_space.dim, cfg, device)
    chunked = ChunkedEnv(env, decoder, QUERY_FREQUENCY, steering_noise(noise_space))
    return run_on_policy_rollouts(
        lambda cursor, g: collect_rollout(chunked, learner, spec, queries, cfg.gamma, cursor, 0, g),
        learner.update,
        reset(chunked, 0, 0),
        steps,
    )


def dppo_figures(env, decoder, steps: int, queries: int, device: str) -> OnPolicyFigures:
    """DPPO (the issue's settings but ``queries`` per rollout) on ``decoder``'s π0, which it fine-tunes in place."""
    from app.ppo import spec as ppo_spec
    from policies.dppo import ChunkAsNoise, DPPOConfig, DPPODecoder, DPPOLearner, collect_dppo_rollout
    from tacex_dsrl.ppo_train import reset
    from tacex_dsrl.rollout import ChunkedEnv

    cfg = DPPOConfig(minibatches=min(4, queries))
    dppo = DPPODecoder.from_vla(decoder, cfg)
    spec = ppo_spec(env, 64, 0)
    torch.manual_seed(0)
    learner = DPPOLearner(dppo.chain, spec, cfg, device)
    chunked = ChunkedEnv(env, ChunkAsNoise(), QUERY_FREQUENCY)
    return run_on_policy_rollouts(
        lambda cursor, g: collect_dppo_rollout(chunked, dppo, learner, spec, queries, cursor, 0, g),
        learner.update,
        reset(chunked, 0, 0),
        steps,
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=160, help="env steps per variant")
    p.add_argument("--batch-size", type=int, default=None, help="SAC minibatch (default: the paper's)")
    p.add_argument("--utd", type=int, default=None, help="SAC updates per env step (default: the paper's)")
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--rollout-queries", type=int, default=4, help="PPO / DPPO queries per rollout (paper: 512)")
    p.add_argument("--variants", default="dsrl-sac,dsrl-tacex,dsrl-ppo,dppo", help="comma-separated subset")
    p.add_argument("--device", default="cpu")
    args = p.parse_args(argv)
    chosen = [v.strip() for v in args.variants.split(",") if v.strip()]
    known = ("dsrl-sac", "dsrl-tacex", "dsrl-ppo", "dppo")
    if "dsrl-sac" not in chosen or set(chosen) - set(known):
        p.error(f"--variants must include dsrl-sac (the reference) and name only {', '.join(known)}")

    import tasks
    from app.evaluate import decoder_image_size
    from policies.dsrl import make_variant
    from tacex_dsrl.config import LearnerConfig
    from tacex_dsrl.dsrl import DSRLConfig, train_dsrl
    from tacex_dsrl.weights import parse_weights

    cfg = LearnerConfig()
    train = {
        "warmup_steps": args.warmup,
        "query_frequency": QUERY_FREQUENCY,
        **{k: v for k, v in (("batch_size", args.batch_size), ("utd", args.utd)) if v},
    }
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, **train))
    decoder = pf.load_tiny("pi0", device=args.device)
    env = tasks.make_env("libero_90/58", tactile=True, image_size=decoder_image_size(decoder), seed=0)
    decoder.instruction = env.unwrapped.task_description
    run_cfg = DSRLConfig(
        total_env_steps=args.steps,
        eval_every=10**9,
        eval_episodes=0,
        checkpoint_every=10**9,
        replay_capacity=1000,
        device=args.device,
    )
    print(
        f"task 58, small pi0, steps={args.steps} device={args.device}, chunk {QUERY_FREQUENCY}; SAC: "
        f"batch={cfg.train.batch_size} utd={cfg.train.utd} warmup={cfg.train.warmup_steps}; PPO/DPPO: "
        f"{args.rollout_queries} queries per rollout"
    )
    rates: dict[str, tuple[float, float]] = {}  # variant -> (env steps/s, gradient steps/s of update time)
    for name, weights in (("dsrl-sac", None), ("dsrl-tacex", parse_weights("1,1,0"))):
        if name not in chosen:
            continue
        variant = TimedVariant(make_variant(name, weights))
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            _, state = train_dsrl(
                env, decoder, decoder.noise_space("tiled"), variant, cfg, run_cfg, out, progress=False
            )
            wall = time.perf_counter() - t0
        rates[name] = (state.env_step / wall, state.updates / max(variant.update_seconds, 1e-9))
        print(
            f"{name:12s} {rates[name][0]:7.2f} env steps/s  {rates[name][1]:7.2f} gradient steps/s  "
            f"({state.env_step} env steps, {state.updates} gradient steps, {wall:.1f} s)"
        )
    on_policy = {"dsrl-ppo": ppo_figures, "dppo": dppo_figures}
    for name, measure in on_policy.items():
        if name not in chosen:
            continue
        policy_decoder = decoder if name == "dsrl-ppo" else pf.load_tiny("pi0", device=args.device)
        policy_decoder.instruction = decoder.instruction
        f = measure(env, policy_decoder, args.steps, args.rollout_queries, args.device)
        rates[name] = (f.env_steps / f.wall_s, f.gradient_steps / max(f.update_s, 1e-9))
        print(
            f"{name:12s} {rates[name][0]:7.2f} env steps/s  {rates[name][1]:7.2f} gradient steps/s  "
            f"({f.env_steps} env steps, {f.updates} updates of {f.gradient_steps // max(f.updates, 1)} "
            f"gradient steps, {1e3 * f.update_s / max(f.updates, 1):.0f} ms per update, {f.wall_s:.1f} s)"
        )
        if name == "dppo":
            per_step = f.saved_bytes / max(f.gradient_steps, 1) / 2**20
            cuda = f", CUDA peak {f.cuda_peak_bytes / 2**20:.1f} MiB per update" if f.cuda_peak_bytes else ""
            print(f"{'':12s} memory: autograd saves {per_step:.1f} MiB per minibatch step{cuda}")
    sac = rates["dsrl-sac"]
    for name, (env_rate, grad_rate) in rates.items():
        if name != "dsrl-sac":
            print(
                f"ratio  {name} / dsrl-sac  env steps/s {env_rate / sac[0]:.3f}x   "
                f"gradient steps/s {grad_rate / sac[1]:.3f}x"
            )
    env.close()
    return 0


if __name__ == "__main__":
    with pf.shrunk_pi0():
        sys.exit(main())
