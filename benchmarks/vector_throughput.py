"""Env steps per second against the number of envs (``--num-envs``), measured side by side in one run.

Parts (``--parts``, default all three):

* ``random``: uniform random actions on ``explore/<scene>`` with the camera
  (the render is the cost an env worker takes off the main process). N = 1 is
  today's single in-process env and the rollout core's ``Collector``; N > 1 is
  an ``EnvPool`` of N workers and ``tacex_dsrl.rollout.VectorCollector`` (exploration's schedule)
  (episode rounds). Goal on 2 cores: N = 2 at least 1.6x N = 1.
* ``learner``: the same with the CPU preset's learner updating
  (``tacex_dsrl.explore_experiment.cpu_learner_config``, variant ``--weights``,
  default 1,1,0, which reads the camera), UTD 1 per env step collected; only
  the steps after the warm-up are timed. N = 1 is today's loop (act, step,
  store, update, one after the other); with N > 1 the updates run while the
  envs step. Goal: at least 1.3x today's loop.
* ``dsrl``: DSRL on LIBERO with a batched decode, measured by
  ``benchmarks/vector_dsrl.py`` (its ``measure_dsrl(n_values) -> list[dict]``) when that module exists;
  `dsrl_part` is the hook.

Every measurement builds its envs afresh (a pool's start-up and the first
reset are not timed), runs the untimed warm-up, then times ``--steps`` env
steps (later resets included).
The N values of a part alternate within each of ``--repeats`` rounds, so a
shared, loaded CPU slows them alike; medians and the ratio to N = 1 are
printed.

Usage:
    MUJOCO_GL=egl python -m benchmarks.vector_throughput [--n 1,2,4] [--steps 300] [--warmup 200] [--repeats 2]
        [--parts random,learner,dsrl] [--scene single] [--weights 1,1,0] [--threads 1] [--spins 0,0.005]
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import importlib
import statistics
import time

import numpy as np
import torch

from tacex_dsrl.vector import SPIN_S


def scene_env(scene: str, images: bool, episode_steps: int, seed: int, i: int):
    """Env i of a measurement (module-level: the pool's workers unpickle it)."""
    import tasks
    from tacex_dsrl.vector import worker_seed

    return tasks.make_env(f"explore/{scene}", images=images, max_episode_steps=episode_steps, seed=worker_seed(seed, i))


def measure(
    n: int,
    weights: str | None,
    steps: int,
    warmup: int,
    scene: str = "single",
    episode_steps: int = 50,
    seed: int = 0,
    spin: float = SPIN_S,
) -> dict:
    """Env steps per second of ``steps`` timed steps with ``n`` envs (the camera on).

    Args:
        n: Envs: 1 is the single in-process env and ``Collector``; more is an ``EnvPool`` and ``VectorCollector``.
        weights: The learner's modality weights (cpu preset learner), or None for random actions.
        steps: Timed env steps (after the warm-up).
        warmup: Untimed env steps of random actions first (the learner's warm-up).
        scene: ``single`` or ``multi``.
        episode_steps: Episode length.
        seed: Seed.
        spin: The pool workers' ``spin`` (N > 1).

    Returns:
        ``{"n", "env_steps_per_s", "updates_per_s", "seconds"}``.
    """
    from tacex_dsrl.exploration import _exploration_store, make_buffer, spec_of
    from tacex_dsrl.explore_experiment import as_variant, cpu_learner_config, modalities
    from tacex_dsrl.rollout import Collector, VectorCollector, uniform_actions
    from tacex_dsrl.vector import EnvPool

    torch.manual_seed(seed)
    cfg = cpu_learner_config()
    train = dataclasses.replace(cfg.train, warmup_steps=warmup)
    make = functools.partial(scene_env, scene, True, episode_steps, seed)
    env = make(0) if n == 1 else EnvPool(make, n, spin=spin)
    try:
        variant = as_variant(weights or "random")  # what the run stores and reads, as explore_run has it
        spec = spec_of(env.observation_space, modalities(variant))
        learner = variant.make_learner(spec, 4, cfg)
        buffer = make_buffer(spec, 4, 1, warmup + steps + n, seed)
        args = (buffer, train, uniform_actions(np.random.default_rng(seed), 4), learner)
        store = _exploration_store("none", train.discount)
        if isinstance(env, EnvPool):
            vector = VectorCollector(env, *args, store=store, earn="started", reorder_rounds=True)
            vector.reset_round()  # untimed, as the single env's first reset: the workers' renderers start here
            counters, advance = vector.counters, functools.partial(_rounds, vector)
        else:
            single = Collector(env, *args, store=store)
            single.reset(seed=seed)
            counters, advance = single.counters, functools.partial(_episodes, single)
        advance(warmup)
        start, steps0, updates0 = time.perf_counter(), counters.env_step, counters.updates
        advance(warmup + steps)
        seconds = time.perf_counter() - start
    finally:
        env.close()
    return {
        "n": n,
        "spin": spin,
        "env_steps_per_s": (counters.env_step - steps0) / seconds,
        "updates_per_s": (counters.updates - updates0) / seconds,
        "seconds": seconds,
    }


def _episodes(collector, until: int) -> None:
    while collector.counters.env_step < until:
        if collector.step().done:
            collector.reset()


def _rounds(collector, until: int) -> None:
    while collector.counters.env_step < until:
        if not collector.active:
            collector.reset_round()
        collector.step(limit=until - collector.counters.env_step)


def compare(n_values: list[int], weights: str | None, args: argparse.Namespace) -> list[dict]:
    """Median figures per N, the N values alternating within each repeat."""
    spins = [float(x) for x in args.spins.split(",")] if args.spins else [SPIN_S]
    cases = [(n, spin) for n in n_values for spin in ([SPIN_S] if n == 1 else spins)]
    runs: dict[tuple, list[dict]] = {case: [] for case in cases}
    warmup = args.warmup if weights else 0
    for r in range(args.repeats):
        for n, spin in cases:
            runs[n, spin].append(measure(n, weights, args.steps, warmup, args.scene, args.episode_steps, r, spin))
    return [
        {
            "n": n,
            "spin": spin,
            "env_steps_per_s": statistics.median(m["env_steps_per_s"] for m in runs[n, spin]),
            "updates_per_s": statistics.median(m["updates_per_s"] for m in runs[n, spin]),
        }
        for n, spin in cases
    ]


def print_rows(title: str, rows: list[dict], goal: str) -> None:
    """One line per N with its ratio to the first row (N = 1)."""
    print(title)
    base = rows[0]["env_steps_per_s"]
    for row in rows:
        updates = f", {row['updates_per_s']:.1f} updates/s" if row.get("updates_per_s") else ""
        ratio = row["env_steps_per_s"] / base
        spin = f", spin {row['spin'] * 1e3:g} ms" if row["n"] > 1 else ""
        print(f"  N={row['n']}{spin}: {row['env_steps_per_s']:.1f} env steps/s{updates} ({ratio:.2f}x N=1)")
    print(f"  goal: {goal}")


def dsrl_part(n_values: list[int]) -> None:
    """The DSRL figures of ``benchmarks/vector_dsrl.py`` (``measure_dsrl(n_values) -> list[dict]``), if present.

    Each row is printed as its ``key=value`` pairs; a row with ``n`` and ``env_steps_per_s`` also gets the
    ratio to the first row.
    """
    try:
        module = importlib.import_module("benchmarks.vector_dsrl")
    except ModuleNotFoundError as err:
        if err.name not in ("benchmarks.vector_dsrl",):
            raise
        print("(c) DSRL: benchmarks/vector_dsrl.py is not there yet; part skipped")
        return
    rows = module.measure_dsrl(n_values)
    print("(c) DSRL (benchmarks/vector_dsrl.py):")
    base = rows[0].get("env_steps_per_s") if rows else None
    for row in rows:
        cells = ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items())
        ratio = f" ({row['env_steps_per_s'] / base:.2f}x first row)" if base and "env_steps_per_s" in row else ""
        print(f"  {cells}{ratio}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--n", default="1,2,4", help="comma list of env counts; the first should be 1 (default: 1,2,4)")
    parser.add_argument("--steps", type=int, default=300, help="timed env steps per measurement (default: 300)")
    parser.add_argument(
        "--warmup", type=int, default=200, help="untimed warm-up steps of the learner part (default: 200)"
    )
    parser.add_argument("--repeats", type=int, default=2, help="alternating rounds of measurements (default: 2)")
    parser.add_argument("--parts", default="random,learner,dsrl", help="comma list of random, learner, dsrl")
    parser.add_argument("--scene", default="single", help="exploration scene (default: single)")
    parser.add_argument("--episode-steps", type=int, default=50, help="episode length (default: 50)")
    parser.add_argument("--weights", default="1,1,0", help="the learner part's variant (default: 1,1,0)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads of the main process (default: 1)")
    parser.add_argument(
        "--spins",
        default="",
        help="comma list of the pool workers' spin in seconds, each measured for every N > 1 (e.g. 0,0.005: "
        "blocking workers beside the default; default: the pool's default only)",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    n_values = [int(n) for n in args.n.split(",")]
    parts = [p.strip() for p in args.parts.split(",")]
    print(
        f"explore/{args.scene}, camera on, {args.steps} timed steps x {args.repeats} repeats, "
        f"episodes of {args.episode_steps}, torch threads {args.threads}"
    )
    if "random" in parts:
        rows = compare(n_values, None, args)
        print_rows("(a) random actions:", rows, "N=2 >= 1.6x N=1 on 2 cores")
    if "learner" in parts:
        rows = compare(n_values, args.weights, args)
        print_rows(
            f"(b) learning ({args.weights}, cpu preset learner, UTD 1 per env step, after {args.warmup} warm-up steps; "
            "N=1 is today's single-env loop):",
            rows,
            ">= 1.3x today's single-env loop",
        )
    if "dsrl" in parts:
        dsrl_part(n_values)


if __name__ == "__main__":
    main()
