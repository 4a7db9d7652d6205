"""Does the tactile information gain still separate pad contact from free space under Gaussian sensor noise?

Data: as `gain_separation.py` (explore/single, one scripted grasp in every 20
episodes among uniform random moves), collected once per noise level with
the env behind `tasks.tactile_noise.TactileNoise` (``gaussian=SIGMA`` newtons
per taxel, channel and step). The behaviour reads only the state and its own
random stream, so every level replays the same physics and the same
contact/free labels (``info`` comes from the true forces); only what the
learner sees differs. Each level trains a (0,1,0) learner's ensemble with
`gain_separation.measure` (the same learner, updates and read-out) and reports
||sigma^iota|| on pad-contact and on free transitions, their ratio
sigma^iota(contact)/sigma^iota(free), the AUC P(bonus(contact) > bonus(free))
and d' (mean separation in free-space stds).

``--denoise 0,4`` measures each level twice on the same physics and the same
noise draws: raw (0), and behind the calibrated deadband denoiser
``denoise=4`` (`tasks.tactile_noise`: per-taxel tare and noise std from
free-space readings at each reset; values within 4 stds read zero). ``--json``
writes every (level, arm, seed) row, for experiments/noise_study.sh's table,
and a re-run with the same file measures only the rows it lacks. Without
noise the denoiser passes every reading unchanged (its calibrated std is 0),
so the denoised arm at level 0 is the raw one and is not measured twice.

For scale: a 0.1 kg object resting on a pad reads 0.98 N summed over its
cells, so a single taxel of a light contact reads a few hundredths of a
newton to a few tenths, and the 40 N squeeze of the cube about 0.3 N per taxel
at most (tasks/safety.py).

Usage:
    MUJOCO_GL=egl python benchmarks/tactile_noise_gain.py [--levels 0,0.01,0.03,0.1] [--seeds 0,1,2]
        [--denoise 0,4] [--updates 400] [--json rows.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from gain_separation import BASE, measure  # benchmarks/ is the script's directory

import tasks
from tacex_dsrl.exploration import make_buffer, mixed_behaviour, run_exploration, spec_of
from tasks.explore.scripted import ScriptedGrasp
from tasks.tactile_noise import TactileNoise, TactileNoiseConfig

GRASP_EVERY = 20


def noisy_buffer(sigma: float, seed: int, episodes: int, k: float = 0.0):
    """The mixed contact/free data of `gain_separation` seen through ``gaussian=sigma`` (and ``denoise=k``)."""
    env = tasks.make_env("explore/single", images=False, max_episode_steps=ScriptedGrasp.LENGTH, seed=seed)
    env = TactileNoise(env, TactileNoiseConfig(gaussian=sigma, denoise=k), seed=seed)
    spec = spec_of(env.observation_space, ("tactile", "state"))
    steps = episodes * ScriptedGrasp.LENGTH
    buffer = make_buffer(spec, 4, 1, steps, seed)
    run_exploration(
        env,
        None,
        buffer,
        steps,
        BASE.train,
        seed=seed,
        behaviour=mixed_behaviour(ScriptedGrasp(env), GRASP_EVERY, 4, seed),
    )
    env.close()
    return buffer


def arm_name(k: float) -> str:
    """``raw`` for no denoiser, else ``denoise=K``."""
    return f"denoise={k:g}" if k else "raw"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--levels", default="0,0.01,0.03,0.1", help="Gaussian noise stds in newtons")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--denoise", default="0", help="deadbands K of the denoiser, in noise stds (0: raw)")
    parser.add_argument("--updates", type=int, default=400)
    parser.add_argument("--episodes", type=int, default=60)
    parser.add_argument("--aggregation", default="norm", choices=("norm", "log_ratio"))
    parser.add_argument("--json", type=Path, default=None, help="write every (level, arm, seed) row here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    levels, seeds = [float(x) for x in args.levels.split(",")], [int(s) for s in args.seeds.split(",")]
    arms = [float(k) for k in args.denoise.split(",")]
    start = time.perf_counter()
    per_seed: list[dict] = json.loads(args.json.read_text()) if args.json and args.json.exists() else []
    done = {(r["noise"], r["arm"], r["seed"]) for r in per_seed}  # a re-run with the same --json resumes
    loaded = len(per_seed)
    for sigma in levels:
        for seed in seeds:  # seed by seed, each with every arm: a stopped run keeps paired rows
            for k in arms:
                if (sigma, arm_name(k), seed) in done or (k and not sigma):  # no noise: the denoiser passes all
                    continue
                row = measure(args.aggregation, noisy_buffer(sigma, seed, args.episodes, k), args.updates, seed)
                per_seed.append({"noise": sigma, "arm": arm_name(k), "seed": seed, **row})
                if args.json:  # rewritten after each row: a stopped run keeps what it measured
                    args.json.write_text(json.dumps(per_seed, indent=1))
    print(
        f"explore/single, {args.episodes} episodes per seed (1 scripted grasp per {GRASP_EVERY}), seeds {args.seeds}, "
        f"{args.updates} updates, aggregation {args.aggregation}, Gaussian tactile noise; mean (s.e.) over seeds "
        f"({len(per_seed) - loaded} rows measured in {time.perf_counter() - start:.0f} s, {loaded} read from --json)"
    )
    keys = ["sigma contact", "sigma free", "sigma ratio", "AUC", "d'"]
    print(f"{'noise (N)':>10s} {'arm':>11s} " + " ".join(f"{k:>15s}" for k in keys))
    table = {}
    for sigma in levels:
        for k in arms:
            rs = [r for r in per_seed if r["noise"] == sigma and r["arm"] == arm_name(0 if not sigma else k)]
            rs = [r for r in rs if r["seed"] in seeds]
            if not rs:
                continue
            # s.e.: sample std / sqrt(n), 0 for one seed
            se = {key: np.std([r[key] for r in rs], ddof=1) / np.sqrt(len(rs)) if len(rs) > 1 else 0.0 for key in keys}
            m = {key: (float(np.mean([r[key] for r in rs])), float(se[key])) for key in keys}
            table[sigma, k] = m
            print(
                f"{sigma:10.3g} {arm_name(k):>11s} " + " ".join(f"{m[key][0]:8.3f} ({m[key][1]:.3f})" for key in keys)
            )
    base = min(levels)  # the ratios are against the quietest level's raw arm
    clean = table.get((base, arms[0]), {"sigma ratio": (float("nan"), 0.0)})["sigma ratio"][0]
    for (sigma, k), m in table.items():
        print(
            f"noise {sigma:g} N {arm_name(k)}: sigma ratio {m['sigma ratio'][0]:.2f} "
            f"({m['sigma ratio'][0] / clean:.2f}x of noise {base:g} {arm_name(arms[0])}), AUC {m['AUC'][0]:.3f}"
        )


if __name__ == "__main__":
    main()
