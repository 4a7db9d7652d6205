"""DSRL with ``--num-envs``: batched decode against one, and training env steps/s against N, side by side.

Two figures, both on LIBERO-90 task 58 with the small π0 of ``policies.tiny``
(shrunk, random weights, no download), measured in one run:

* **batched decode**: one ``VLADecoder.decode`` of B task-58 observations
  (default 4, with B noises) against one decode of 1, interleaved round by
  round so load drift hits both alike; the ratio median(B) / median(1) has the
  goal <= 2 (the issue's "batched decode of 4 observations <= 2x the time of
  one");
* **training throughput**: env steps per second of wall time of DSRL-SAC
  (``tacex_dsrl.dsrl.train_dsrl``: decode, physics, the renders on query,
  updates) with N = 1 (one env in this process, today's loop) and N = 2, 4
  (an ``EnvPool`` of N workers: one batched decode per query, the chunks run in
  the workers while the learner updates), and each N's ratio to N = 1. The
  pools are started before the clock starts.

``measure_dsrl(n_values)`` returns the figures as rows (one per N, then the
decode row; ``benchmarks/vector_throughput.py`` imports it); run as a script it
prints them. Keep the sizes tiny on a shared
machine; the lead measures on a quiet one.

    python benchmarks/vector_dsrl.py                          # steps 240, N = 1,2,4, decode batch 4
    python benchmarks/vector_dsrl.py --steps 80 --rounds 3 --num-envs 1,2
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import tempfile
import time
from pathlib import Path

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch

from policies import tiny as pf

TASK = "libero_90/58"


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def measure_decode(decoder, observations: list[dict], rounds: int = 5, calls: int = 2) -> dict:
    """Seconds of one decode of ``len(observations)`` observations against one decode of the first alone.

    Args:
        decoder: A loaded ``VLADecoder``.
        observations: B env observations (B >= 2).
        rounds: Interleaved rounds.
        calls: Calls of each per round.

    Returns:
        ``{"batch", "one_s", "batch_s", "ratio", "per_observation_ratio"}`` (medians).
    """
    from tacex_dsrl.rollout import stack_observations

    batch = len(observations)
    stacked = stack_observations(observations)
    generator = torch.Generator().manual_seed(0)
    one_noise, batch_noise = decoder.sample_noise(1, generator), decoder.sample_noise(batch, generator)
    decoder.decode(observations[0], one_noise)  # warm-up (the tokenizer memo, allocator)
    decoder.decode(stacked, batch_noise)
    ones, batched = [], []
    for _ in range(rounds):
        ones += [_timed(lambda: decoder.decode(observations[0], one_noise)) for _ in range(calls)]
        batched += [_timed(lambda: decoder.decode(stacked, batch_noise)) for _ in range(calls)]
    one_s, batch_s = statistics.median(ones), statistics.median(batched)
    return {
        "batch": batch,
        "one_s": one_s,
        "batch_s": batch_s,
        "ratio": batch_s / one_s,
        "per_observation_ratio": batch_s / (batch * one_s),
    }


def measure_train(decoder, num_envs: int, steps: int, learner_cfg, device: str = "cpu") -> dict:
    """Env steps/s of a DSRL-SAC run of ``steps`` env steps on ``num_envs`` task-58 envs.

    Args:
        decoder: The loaded ``VLADecoder`` (its instruction set).
        num_envs: 1: one env in this process; N > 1: an ``EnvPool`` of N workers (started before the clock).
        steps: Env steps of the run.
        learner_cfg: Learner sizes and schedule.
        device: Torch device of the learner.

    Returns:
        ``{"num_envs", "env_steps", "updates", "seconds", "env_steps_per_s"}``.
    """
    import tasks
    from app.evaluate import decoder_image_size, open_pool
    from policies.dsrl import make_variant
    from tacex_dsrl.dsrl import DSRLConfig, train_dsrl

    size = decoder_image_size(decoder)
    if num_envs == 1:
        env = tasks.make_env(TASK, tactile=True, image_size=size, seed=0)
    else:
        env = open_pool(
            num_envs,
            task=TASK,
            image_size=size,
            max_episode_steps=None,
            tactile_noise=None,
            max_contact_force=None,
            seed=0,
        )
    run_cfg = DSRLConfig(
        total_env_steps=steps,
        eval_every=10**9,
        eval_episodes=0,
        checkpoint_every=10**9,
        replay_capacity=1000,
        device=device,
        num_envs=num_envs,
    )
    try:
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            _, state = train_dsrl(
                env,
                decoder,
                decoder.noise_space("tiled"),
                make_variant("dsrl-sac"),
                learner_cfg,
                run_cfg,
                out,
                False,
                False,
            )
            seconds = time.perf_counter() - start
    finally:
        env.close()
    return {
        "num_envs": num_envs,
        "env_steps": state.env_step,
        "updates": state.updates,
        "seconds": seconds,
        "env_steps_per_s": state.env_step / seconds,
    }


def measure_dsrl(
    num_envs: tuple[int, ...] | list[int] = (1, 2, 4),
    steps: int = 240,
    decode_batch: int = 4,
    rounds: int = 5,
    batch_size: int = 64,
    utd: int = 4,
    warmup: int = 20,
    device: str = "cpu",
    verbose: bool = False,
) -> list[dict]:
    """Both figures (see the module docstring), printed with their ratios when ``verbose``.

    Args:
        num_envs: The N of the training runs (the first is the ratios' base; 1 is today's loop).
        steps: Env steps per training run.
        decode_batch: Observations of the batched decode.
        rounds: Interleaved decode rounds.
        batch_size: SAC batch size.
        utd: Updates per transition.
        warmup: Warm-up env steps.
        device: Torch device of the VLA and the learner.
        verbose: Print the figures.

    Returns:
        One row per N (``n``, ``env_steps``, ``updates``, ``seconds``, ``env_steps_per_s``, ``ratio`` to the
        first N), then the decode row (``decode_batch``, ``decode_one_ms``, ``decode_batch_ms``,
        ``decode_ratio``: batch over one, goal <= 2, ``decode_per_observation_ratio``).
    """
    import tasks
    from app.evaluate import decoder_image_size
    from tacex_dsrl.config import LearnerConfig

    num_envs = tuple(num_envs)
    cfg = LearnerConfig()
    cfg = dataclasses.replace(
        cfg, train=dataclasses.replace(cfg.train, batch_size=batch_size, utd=utd, warmup_steps=warmup)
    )
    decoder = pf.load_tiny("pi0", device=device)  # built under policies.tiny.shrunk_pi0
    env = tasks.make_env(TASK, tactile=True, image_size=decoder_image_size(decoder), seed=0)
    try:
        decoder.instruction = env.unwrapped.task_description
        observations = [env.reset(seed=s)[0] for s in range(decode_batch)]
    finally:
        env.close()
    decode = measure_decode(decoder, observations, rounds)
    if verbose:
        print(
            f"{TASK}, small pi0, device={device}: decode of {decode['batch']} observations "
            f"{decode['batch_s'] * 1e3:.1f} ms against {decode['one_s'] * 1e3:.1f} ms for 1: "
            f"ratio {decode['ratio']:.2f}x (goal <= 2x), {decode['per_observation_ratio']:.2f}x per observation"
        )
    rows: list[dict] = []
    for n in num_envs:
        result = measure_train(decoder, n, steps, cfg, device)
        row = {"n": n, **{k: v for k, v in result.items() if k != "num_envs"}}
        row["ratio"] = row["env_steps_per_s"] / rows[0]["env_steps_per_s"] if rows else 1.0
        rows.append(row)
        if verbose:
            print(
                f"DSRL-SAC N={n}: {row['env_steps_per_s']:6.2f} env steps/s ({row['env_steps']} env steps, "
                f"{row['updates']} updates, {row['seconds']:.1f} s), {row['ratio']:.2f}x N={num_envs[0]} "
                f"(batch {batch_size}, utd {utd}, warm-up {warmup})"
            )
    rows.append(
        {
            "decode_batch": decode["batch"],
            "decode_one_ms": decode["one_s"] * 1e3,
            "decode_batch_ms": decode["batch_s"] * 1e3,
            "decode_ratio": decode["ratio"],
            "decode_per_observation_ratio": decode["per_observation_ratio"],
        }
    )
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--num-envs", default="1,2,4", help="comma-separated N of the training runs")
    p.add_argument("--steps", type=int, default=240, help="env steps per training run")
    p.add_argument("--decode-batch", type=int, default=4)
    p.add_argument("--rounds", type=int, default=5, help="interleaved decode rounds")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--utd", type=int, default=4)
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--device", default="cpu")
    args = p.parse_args(argv)
    measure_dsrl(
        tuple(int(n) for n in args.num_envs.split(",")),
        args.steps,
        args.decode_batch,
        args.rounds,
        args.batch_size,
        args.utd,
        args.warmup,
        args.device,
        verbose=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
