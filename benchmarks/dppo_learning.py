"""Does DPPO fine-tuning raise a frozen imperfect base policy's success rate? Base vs fine-tuned.

The task and base policy are ``policies/toy.py``: the base policy is the
LeRobot DiffusionPolicy (DDIM) that DSRL steers in ``dsrl_learning.py``;
DPPO's task is the open world with a deadline (``toy.dppo_env``: reach the
goal within ``toy.DPPO_DEADLINE`` steps), which the base policy makes about
40 % of the time. DPPO (``policies.dppo``: 10 denoising steps, the last 5
fine-tuned, sigma 0.1, only the U-Net's output projection trains;
``toy.dppo_toy_config``) trains for ``--env-steps``; both measurements are the
app's DPPO evaluation on the same reset seeds and x_0 draws.

Why not the two-passage task DSRL steers: its success is which passage the
first chunk takes, and none of that choice depends on the draws of the last 5
of 10 steps (``tests/test_dppo.py``), so the policy gradient has no signal
there; speed does depend on them (about a third of the deadline task's
success variance).

Usage: python benchmarks/dppo_learning.py [--seeds 0 1 2] [--episodes 100] [--env-steps 30000] [--queries 64]
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import torch

from policies import toy


def _fmt(r: dict) -> str:
    return f"{r['success_rate']:.2f} ± {r['success_stderr']:.2f}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--episodes", type=int, default=100, help="evaluation episodes (same reset seeds and draws)")
    p.add_argument("--env-steps", type=int, default=30_000, help="DPPO training budget")
    p.add_argument("--queries", type=int, default=64, help="chunk transitions per DPPO update")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", type=Path, help="also write the per-seed results here")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    results = []
    header = ("seed", 4), ("base", 11), ("fine-tuned", 11), ("gain", 5), ("env steps", 9), ("updates", 7), ("DPPO s", 6)
    print("  ".join(f"{name:>{width}}" for name, width in header))
    for seed in args.seeds:
        with tempfile.TemporaryDirectory(prefix="dppo-learning-") as tmp:
            r = toy.dppo_experiment(Path(tmp), seed, args.episodes, args.env_steps, args.queries)
        results.append(r)
        gain = r["tuned"]["success_rate"] - r["base"]["success_rate"]
        print(
            f"{seed:>4}  {_fmt(r['base']):>11}  {_fmt(r['tuned']):>11}  {gain:>+5.2f}  {r['env_steps']:>9}  "
            f"{r['updates']:>7}  {r['dppo_wall_s']:>6.0f}",
            flush=True,
        )
    n = len(results)
    gains = [r["tuned"]["success_rate"] - r["base"]["success_rate"] for r in results]
    mean = sum(gains) / n
    se = math.sqrt(sum((g - mean) ** 2 for g in gains) / (n - 1) / n) if n > 1 else float("nan")
    for key in ("base", "tuned"):
        print(f"mean {key:>5}: {sum(r[key]['success_rate'] for r in results) / n:.3f} over {n} seeds")
    print(
        f"paired gain: {mean:+.3f} ± {se:.3f} (s.e. over seeds); budget {args.env_steps} env steps per seed, "
        f"{args.threads} thread(s)"
    )
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    start = time.perf_counter()
    main()
    print(f"script wall {time.perf_counter() - start:.0f} s")
