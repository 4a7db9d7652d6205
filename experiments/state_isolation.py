"""Does state curiosity (0,0,1) find contact because the state itself reveals contact?

The exploration scenes' ``state`` is the pad-centre position (3), the two
finger joint positions (2) and the carrier velocity (3). Fingers that close
on an object stop short of closing, and a hand pushing an object slows down:
both are contact made visible in proprioception, so a disagreement on the
state can reward contact without any tactile weight. This script measures
it: the main job's short problem (``--preset short``: 4000 steps, the hand
starting above the cube) for (0,0,1) and (0,1,0), each with the full state
and with the position-only state (the 3 pad-centre coordinates; fingers and
velocity hidden from the policy and from the ensemble's targets), plus
random, over several seeds. Prints pad contact over the last 20% of steps
per arm (mean ± s.e. and per seed) and writes a JSON and Markdown table.

Usage:
    MUJOCO_GL=egl python experiments/state_isolation.py [--out /work/iso] [--seeds 0,1,2]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.explore import scene_env  # noqa: E402
from tacex_dsrl import explore_experiment as ex  # noqa: E402

POSITION = slice(0, 3)  # pad-centre position in ExploreEnv's state vector


class PositionOnlyState(gym.ObservationWrapper):
    """Keeps only the pad-centre position of ``state`` (finger joints and carrier velocity hidden)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        space = dict(env.observation_space.spaces)
        space["state"] = spaces.Box(-np.inf, np.inf, (POSITION.stop - POSITION.start,), np.float32)
        self.observation_space = spaces.Dict(space)

    def observation(self, observation: dict) -> dict:
        return {**observation, "state": observation["state"][POSITION]}


ARMS = {
    "0,0,1 full state": ("0,0,1", False),
    "0,0,1 position only": ("0,0,1", True),
    "0,1,0 full state": ("0,1,0", False),
    "0,1,0 position only": ("0,1,0", True),
    "random": ("random", False),
}


def run_arm(name: str, seed: int, cfg: ex.ExperimentConfig, root: Path) -> float:
    """Pad contact (last 20%) of one arm and seed; reuses a finished run's explore.json."""
    variant, position_only = ARMS[name]
    out = root / name.replace(" ", "_").replace(",", "") / f"seed{seed}"
    done = out / "explore.json"
    if done.exists():
        return json.loads(done.read_text())["pad_contact_frequency"]
    env, _ = scene_env(cfg, "single", seed, images=False)
    if position_only:
        env = PositionOnlyState(env)
    try:
        result = ex.explore_run(env, "single", variant, seed, cfg, out)
    finally:
        env.close()
    (out / "buffer.safetensors").unlink(missing_ok=True)
    return result["pad_contact_frequency"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/state-isolation"))
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--arms", default=";".join(ARMS), help="semicolon list of arms")
    args = parser.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    torch.set_num_threads(1)  # as the CLI does: one thread per run, two runs on two cores
    cfg = ex.PRESETS["short"]
    table: dict[str, dict[int, float]] = {}
    for name in args.arms.split(";"):
        table[name] = {}
        for seed in seeds:
            table[name][seed] = run_arm(name, seed, cfg, args.out)
            print(f"{name} seed {seed}: pad contact {table[name][seed]:.3f}", flush=True)
    lines = ["| arm | seeds | pad contact (last 20%), mean ± s.e. | per seed |", "|---|---|---|---|"]
    for name, per_seed in table.items():
        v = np.array(list(per_seed.values()))
        se = v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else 0.0
        lines.append(f"| {name} | {len(v)} | {v.mean():.3f} ± {se:.3f} | {', '.join(f'{x:.3f}' for x in v)} |")
    lines += ["", "Paired per-seed difference of pad contact, (0,1,0) minus (0,0,1), with the same state:", ""]
    lines += ["| state | seeds | difference (mean ± s.e.) | ratio of means |", "|---|---|---|---|"]
    for state in ("full state", "position only"):
        tactile, latent = table.get(f"0,1,0 {state}", {}), table.get(f"0,0,1 {state}", {})
        common = sorted(set(tactile) & set(latent))
        if len(common) < 2:
            continue
        d = np.array([tactile[s] - latent[s] for s in common])
        ratio = np.mean([tactile[s] for s in common]) / max(1e-9, np.mean([latent[s] for s in common]))
        lines.append(f"| {state} | {common} | {d.mean():+.3f} ± {d.std(ddof=1) / np.sqrt(len(d)):.3f} | {ratio:.2f}x |")
    text = "\n".join(lines)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    per_arm = {k: {str(s): x for s, x in v.items()} for k, v in table.items()}
    (args.out / "state_isolation.json").write_text(json.dumps(per_arm, indent=1))
    (args.out / "state_isolation.md").write_text(text + "\n")


if __name__ == "__main__":
    main()
