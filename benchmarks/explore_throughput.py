"""Env steps per second of the CPU exploration experiment's learning loop.

Two comparisons, both on ``explore/<scene>`` with the CPU experiment's learner
(`tacex_dsrl.explore_experiment.cpu_learner_config`), one torch thread:

1. default: TacEx (one MaxInfoSAC update per step after warm-up) against
   uniform random actions, alternating ``--repeats`` times; medians are printed.
2. ``--before REV``: the same TacEx learning loop under the code of git
   revision REV (the "before" arm) and under the working tree, or ``--after REV``
   (the "after" arm). Each arm is one worker process that builds the env,
   learner and buffer, collects the warm-up (``--warmup`` steps, the preset's
   2000 by default) and then, on each request, times ``--steps`` learning steps
   (act, env step, store, one update). Requests alternate between the arms
   (ABBA order), so a shared, loaded CPU slows both alike; the medians of
   wall-clock and of process-CPU-time steps per second are printed with the
   ratio. ``--grasp-every K`` makes every K-th warm-up episode a scripted grasp,
   so sampled batches hold as many pad contacts as late in a learning run
   (K=2: about a third of the transitions), where the frozen tactile
   features cost the most.

Usage:
    MUJOCO_GL=egl python -m benchmarks.explore_throughput [--steps 300] [--repeats 2] [--scene single] [--weights 1,1,0]
    MUJOCO_GL=egl python -m benchmarks.explore_throughput --before aeb9798 [--steps 200] [--repeats 3] [--grasp-every 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parent.parent


def measure(scene: str, variant: str, steps: int, seed: int) -> tuple[float, float]:
    """(env steps per second, gradient steps per second) of one collection run.

    Args:
        scene: ``single`` or ``multi``.
        variant: Weights like ``1,1,0``, or ``random``.
        steps: Env steps.
        seed: Seed.
    """
    import tasks
    from tacex_dsrl.exploration import make_buffer, run_exploration, spec_of
    from tacex_dsrl.explore_experiment import build_learner, cpu_learner_config, uses_images

    cfg = cpu_learner_config()
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, warmup_steps=min(50, steps // 4)))
    images = uses_images(variant)
    env = tasks.make_env(f"explore/{scene}", images=images, max_episode_steps=50, seed=seed)
    spec = spec_of(env.observation_space, ("image", "tactile", "state") if images else ("tactile", "state"))
    learner = build_learner(variant, spec, 4, cfg)
    buffer = make_buffer(spec, 4, len(env.object_names), steps, seed)
    log = run_exploration(env, learner, buffer, steps, cfg.train, seed)
    env.close()
    return steps / log.seconds, log.grad_steps / log.seconds


def tacex_vs_random(args: argparse.Namespace) -> None:
    """Comparison 1: TacEx against random actions."""
    tacex, rand = [], []
    for r in range(args.repeats):
        tacex.append(measure(args.scene, args.weights, args.steps, r))
        rand.append(measure(args.scene, "random", args.steps, r))
    t_env, t_grad = statistics.median(x[0] for x in tacex), statistics.median(x[1] for x in tacex)
    r_env = statistics.median(x[0] for x in rand)
    print(f"explore/{args.scene}, {args.steps} steps x {args.repeats} repeats, torch threads {args.threads}")
    print(f"TacEx ({args.weights}): {t_env:.1f} env steps/s, {t_grad:.1f} gradient steps/s (UTD 1 after warm-up)")
    print(f"random:        {r_env:.1f} env steps/s (no camera)")
    print(f"ratio random / TacEx env steps per second: {r_env / t_env:.1f}x")


def worker(args: argparse.Namespace) -> None:
    """One arm of comparison 2: warm up, then time ``N`` learning steps per line ``N`` read from stdin.

    It uses only the package API that every revision compared has (``tasks.make_env``, ``make_buffer``,
    ``build_learner``, the rollout ``Collector`` and the exploration store), so that it runs on either tree.
    """
    import numpy as np

    import tasks
    from tacex_dsrl.exploration import _exploration_store, make_buffer, mixed_behaviour, spec_of
    from tacex_dsrl.explore_experiment import build_learner, cpu_learner_config, uses_images
    from tacex_dsrl.rollout import Collector, uniform_actions

    torch.manual_seed(args.seed)
    cfg = cpu_learner_config()
    train = dataclasses.replace(cfg.train, warmup_steps=args.warmup)
    images = uses_images(args.weights)
    env = tasks.make_env(f"explore/{args.scene}", images=images, max_episode_steps=args.episode_steps, seed=args.seed)
    spec = spec_of(env.observation_space, ("image", "tactile", "state") if images else ("tactile", "state"))
    learner = build_learner(args.weights, spec, 4, cfg)
    buffer = make_buffer(spec, 4, len(env.object_names), args.warmup + args.capacity, args.seed)
    rng = np.random.default_rng(args.seed)
    if args.grasp_every:
        from tasks.explore.scripted import ScriptedGrasp

        behaviour = mixed_behaviour(ScriptedGrasp(env), args.grasp_every, 4, args.seed)
    else:
        behaviour = uniform_actions(rng, 4)
    collector = Collector(env, buffer, train, behaviour, learner, store=_exploration_store("none", train.discount))
    collector.reset(seed=args.seed)

    def run(n: int) -> None:
        for _ in range(n):
            if collector.step().done:
                collector.reset()

    run(args.warmup + 5)  # the warm-up, then a few updates (first-call allocations)
    contact = float(buffer.extra("pad_contact").any(-1).mean())
    print(json.dumps({"ready": True, "contact": contact}), flush=True)
    for line in sys.stdin:
        n = int(line)
        wall, cpu = time.perf_counter(), time.process_time()
        run(n)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        print(json.dumps({"wall": n / wall, "cpu": n / cpu}), flush=True)


def tree_of(rev: str, into: Path) -> Path:
    """The repository's files at git revision ``rev``, extracted under ``into``."""
    root = into / rev.replace("/", "_")
    root.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(REPO), "archive", rev], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(root)], input=archive, check=True)
    return root


def before_after(args: argparse.Namespace) -> None:
    """Comparison 2: the learning loop under revision ``--before`` against ``--after`` (default: the working tree)."""
    with tempfile.TemporaryDirectory(prefix="explore_throughput_") as tmp:
        trees = {
            f"before ({args.before})": tree_of(args.before, Path(tmp)),
            f"after ({args.after or 'working tree'})": tree_of(args.after, Path(tmp)) if args.after else REPO,
        }
        flags = [
            f"--{k.replace('_', '-')}={getattr(args, k)}"
            for k in ("scene", "weights", "seed", "warmup", "episode_steps", "grasp_every", "threads")
        ]
        capacity = f"--capacity={args.steps * (args.repeats + 1)}"
        procs = {}
        for name, root in trees.items():
            env = {**os.environ, "PYTHONPATH": str(root), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
            procs[name] = subprocess.Popen(
                [sys.executable, str(Path(__file__).resolve()), "--worker", capacity, *flags],
                cwd=root,
                env=env,
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
            )
        ready = {name: _reply(p) for name, p in procs.items()}
        rates: dict[str, list[dict]] = {name: [] for name in procs}
        names = list(procs)
        for r in range(args.repeats):
            for name in names if r % 2 == 0 else names[::-1]:
                procs[name].stdin.write(f"{args.steps}\n")  # type: ignore[union-attr]
                procs[name].stdin.flush()  # type: ignore[union-attr]
                rates[name].append(_reply(procs[name]))
        for p in procs.values():
            p.stdin.close()  # type: ignore[union-attr]
            p.wait()
    print(
        f"explore/{args.scene} ({args.weights}), cpu preset learner, torch threads {args.threads}, "
        f"{args.warmup} warm-up steps (pad contact in the buffer: "
        + ", ".join(f"{r['contact']:.1%}" for r in ready.values())
        + f"), {args.repeats} alternating timings of {args.steps} learning steps per arm"
    )
    med = {name: {k: statistics.median(x[k] for x in rs) for k in ("wall", "cpu")} for name, rs in rates.items()}
    for name, m in med.items():
        print(f"{name:32s} {m['wall']:7.1f} env steps/s wall clock, {m['cpu']:7.1f} per process CPU second")
    b, a = med[names[0]], med[names[1]]
    print(f"ratio after / before: {a['wall'] / b['wall']:.2f}x wall clock, {a['cpu'] / b['cpu']:.2f}x CPU time")


def _reply(proc: subprocess.Popen) -> dict:
    line = proc.stdout.readline()  # type: ignore[union-attr]
    if not line:
        raise RuntimeError(f"a benchmark worker exited (code {proc.wait()}); see its error above")
    return json.loads(line)


def main() -> None:
    """Runs the comparison asked for and prints the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300, help="env steps per run (per timing with --before)")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--scene", default="single")
    parser.add_argument("--weights", default="0,1,0", help="weights of the learning run (1,1,0 adds the camera)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--before", help="git revision of the 'before' arm: compare its learning loop with --after")
    parser.add_argument("--after", help="git revision of the 'after' arm (default: the working tree)")
    parser.add_argument("--warmup", type=int, default=2000, help="warm-up steps before the timed ones (--before)")
    parser.add_argument("--episode-steps", type=int, default=100, help="episode length (--before; the preset's)")
    parser.add_argument("--grasp-every", type=int, default=0, help="a scripted grasp every K warm-up episodes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--capacity", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.worker:
        worker(args)
    elif args.before:
        before_after(args)
    else:
        tacex_vs_random(args)


if __name__ == "__main__":
    main()
