"""Can the ``cpu`` preset's offline phase learn the lift at all? A positive control for the offline return.

Every variant of the CPU-scale section 4.1 experiment has offline return 0
(``results/explore_cpu_v3``). That can be the data (too few lifts in a 60k-step
reward-free buffer) or the offline learner. This script separates the two: it
builds buffers in ``explore/single`` with the preset's env (100-step episodes,
the hand starting anywhere over the table) in which a share of the episodes are
noisy scripted grasps (``tasks.explore.scripted.ScriptedGrasp``, which lifts the
cube 10 cm and holds it there) and the rest uniform random actions, relabels
them with the scene's pick-and-place reward, and runs the preset's offline phase
on them (`train_offline_policy`: the preset's learner on state + tactile, the
preset's sizes; ``--learner sac`` for SAC) for each budget of updates. After
training it rolls the deterministic policy out and reports what it does: how
low the hand goes, how often the gripper is closed and how far the cube rises.

Usage:
    MUJOCO_GL=egl python experiments/offline_control.py [--shares 0.5,0.1] [--updates 20000]
        [--steps 30000] [--seeds 0] [--learner iql|sac] [--out runs/offline-control]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tacex_dsrl import explore_experiment as ex  # noqa: E402
from tacex_dsrl.exploration import make_buffer, run_exploration, spec_of  # noqa: E402
from tacex_dsrl.offline import FrozenBuffer, relabel  # noqa: E402
from tasks.explore.env import ExploreEnv, pick_place_reward  # noqa: E402
from tasks.explore.scripted import ScriptedGrasp  # noqa: E402

SCENE = "single"
ROLLOUTS = 3  # deterministic episodes of the behaviour readout


def mixed_behaviour(env: ExploreEnv, share: float, noise: float, rng: np.random.Generator):
    """(obs, episode_start) -> action: a noisy scripted grasp in ``share`` of the episodes, else uniform random."""
    script, scripted = ScriptedGrasp(env), [False]

    def act(obs: dict, episode_start: bool) -> np.ndarray:
        if episode_start:
            scripted[0] = bool(rng.random() < share)
        if not scripted[0]:
            return rng.uniform(-1.0, 1.0, 4).astype(np.float32)
        noisy = script(obs, episode_start=episode_start) + noise * rng.standard_normal(4)
        return np.clip(noisy, -1.0, 1.0).astype(np.float32)

    return act


def mean_q(learner, frozen: FrozenBuffer, n: int = 2048) -> float:
    """Mean of min(Q1, Q2) over ``n`` buffer transitions (s, a).

    Above (r_max + alpha * 4 ln 2) / (1 - gamma) the critic has diverged: rewards are at most 1, and no policy on
    the action box [-1, 1]^4 has more entropy than the uniform one (4 ln 2).
    """
    from tacex_dsrl.networks import concat_features

    batch = frozen.sample(n, learner.device)
    with torch.no_grad():
        return float(torch.min(*learner.critic(concat_features(learner.encoder(batch.obs)), batch.actions)).mean())


def behaviour_readout(env: ExploreEnv, learner, seed: int) -> dict:
    """What the deterministic policy does in `ROLLOUTS` episodes: lowest hand z, grip-closed share, cube rise."""
    low, closed, rise = [], [], []
    for i in range(ROLLOUTS):
        obs, _ = env.reset(seed=20_000 + seed * 100 + i)
        rest, zs, grips = env.object_positions()[0, 2], [], []
        for _ in range(env.max_episode_steps):
            action = learner.act(learner.spec.observation(obs, learner.device), deterministic=True)[0].cpu().numpy()
            obs, *_ = env.step(action)
            zs.append(float(obs["state"][2]))
            grips.append(float(action[3]) > 0)
            rise.append(float(env.object_positions()[0, 2] - rest))
        low.append(min(zs))
        closed.append(float(np.mean(grips)))
    return {"hand_min_z": float(np.mean(low)), "grip_closed": float(np.mean(closed)), "cube_max_rise": max(rise)}


def scripted_return(env: ExploreEnv, seed: int, episodes: int) -> float:
    """Mean task return of the noise-free scripted grasp on the evaluation episodes' resets: what a lift scores."""
    script, total = ScriptedGrasp(env), 0.0
    for i in range(episodes):
        obs, _ = env.reset(seed=10_000 + seed + i)  # evaluate_policy's reset seeds
        for t in range(env.max_episode_steps):
            obs, reward, *_ = env.step(script(obs, episode_start=t == 0))
            total += reward
    return total / episodes


def lifts_in_data(rewards: np.ndarray, starts: np.ndarray) -> int:
    """Episodes of the buffer with any positive relabelled reward."""
    episode = np.cumsum(starts.astype(bool)) - 1
    return int(len(np.unique(episode[rewards > 0])))


def run_arm(share: float, seed: int, budgets: list[int], args, out: Path, done: list[dict]) -> list[dict]:
    """Collects one buffer and trains the offline phase on it for each budget; returns one row per budget.

    After each budget, offline_control.json is rewritten with ``done`` (the earlier arms' rows) and this arm's.
    """
    env = ExploreEnv(SCENE, images=False, max_episode_steps=args.episode_steps, seed=seed, start_xy_range=0.12)
    eval_env = ExploreEnv(SCENE, images=False, max_episode_steps=args.episode_steps, seed=seed, start_xy_range=0.12)
    base = ex.PRESETS["cpu"]
    spec = spec_of(env.observation_space, ("tactile", "state"))
    buffer = make_buffer(spec, 4, len(env.object_names), args.steps, seed)
    rng = np.random.default_rng(np.random.SeedSequence([seed, int(share * 1000)]))
    t0 = time.perf_counter()
    log = run_exploration(
        env, None, buffer, args.steps, base.learner.train, seed, behaviour=mixed_behaviour(env, share, args.noise, rng)
    )
    collect_s = time.perf_counter() - t0
    relabelled = relabel(buffer, pick_place_reward(SCENE))
    rewards = relabelled.fields["rewards"][: len(relabelled)]
    data = {
        "share": share,
        "seed": seed,
        "steps": args.steps,
        "pad_contact": float(log.pad_contact.any(-1).mean()),
        "strict_grasp": float(log.grasped.any(-1).mean()),
        "relabelled_reward_sum": float(rewards.sum()),
        "episodes_with_lift": lifts_in_data(rewards, log.episode_starts),
        "episodes": int(log.episode_starts.sum()),
        "collect_seconds": collect_s,
        "scripted_policy_return": scripted_return(eval_env, seed, base.eval_episodes),
    }
    frozen = FrozenBuffer(relabelled)
    rows = []
    for updates in budgets:
        cfg = dataclasses.replace(
            base, offline_learner=args.learner, offline_updates=updates, eval_every=max(1, updates // 10)
        )
        learner, off = ex.train_offline_policy(frozen, eval_env, seed, cfg)
        rows.append(
            {
                **data,
                "learner": args.learner,
                "updates": updates,
                "eval_returns": off.eval_returns,
                "final_return": off.final_return,
                "best_eval_return": max(off.eval_returns),
                "offline_seconds": off.seconds,
                "alpha": learner.alpha.item(),
                "q_data_mean": mean_q(learner, frozen),
                **behaviour_readout(eval_env, learner, seed),
            }
        )
        print(json.dumps({k: v for k, v in rows[-1].items() if k != "eval_returns"}), flush=True)
        (out / "offline_control.json").write_text(json.dumps(done + rows, indent=1))
    env.close()
    eval_env.close()
    return rows


OLD_LEARNER = "sac, raw state"  # rows written before the learner was recorded (and the state standardized)
TABLE_HEADER = (
    "| scripted share | seed | episodes with lift reward | relabelled reward sum | scripted policy's return | learner "
    "| updates | offline return (final 10 evals) | best eval | alpha | mean Q on the data | hand lowest z (m) "
    "| grip closed | cube rise (m) |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
)


def table(rows: list[dict]) -> str:
    """The rows as Markdown."""
    body = "".join(
        f"| {r['share']:.2f} | {r['seed']} | {r['episodes_with_lift']} / {r['episodes']} | "
        f"{r['relabelled_reward_sum']:.1f} | {r['scripted_policy_return']:.1f} | {r.get('learner', OLD_LEARNER)} | "
        f"{r['updates']} | {r['final_return']:.3f} | {r['best_eval_return']:.3f} | "
        f"{'–' if r.get('learner') == 'iql' else format(r['alpha'], '.3f')} | "  # IQL keeps alpha unused
        f"{r.get('q_data_mean', float('nan')):.1f} | {r['hand_min_z']:.3f} | "
        f"{r['grip_closed']:.2f} | {r['cube_max_rise']:.3f} |\n"
        for r in rows
    )
    return TABLE_HEADER + body


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shares", default="0.5,0.1", help="comma list of scripted-episode shares")
    parser.add_argument(
        "--updates", default=str(ex.PRESETS["cpu"].offline_updates), help="comma list of offline update budgets"
    )
    parser.add_argument("--steps", type=int, default=30_000, help="transitions per buffer")
    parser.add_argument("--episode-steps", type=int, default=ex.PRESETS["cpu"].episode_steps)
    parser.add_argument("--noise", type=float, default=0.3, help="std of the Gaussian noise on scripted actions")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--learner", choices=ex.OFFLINE_LEARNERS, default=ex.PRESETS["cpu"].offline_learner)
    parser.add_argument("--out", default="runs/offline-control")
    args = parser.parse_args()
    try:
        shares = [float(s) for s in args.shares.split(",")]
        budgets = [int(u) for u in args.updates.split(",")]
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        parser.error("--shares takes numbers, --updates and --seeds integers, each a comma list (e.g. 0.5,0.1)")
    if not all(0.0 <= s <= 1.0 for s in shares) or min(budgets) < 1 or min(seeds) < 0 or args.steps < 1:
        parser.error("shares must lie in [0, 1], update budgets and --steps be >= 1, seeds >= 0")
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    done: list[dict] = []
    for seed in seeds:
        for share in shares:
            done += run_arm(share, seed, budgets, args, out, done)
    (out / "offline_control.md").write_text(table(done))
    print(table(done))


if __name__ == "__main__":
    main()
