"""``tacex-dsrl eval --num-envs N``: N episodes at a time, one batched decode per query, the results of one env."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from cli.main import main
from policies import tiny as pf
from policies.evaluation import EvalConfig, evaluate
from policies.noise import NoiseSpace
from policies.steering_head import SteeringHead
from tacex_dsrl.config import EncoderConfig, SACConfig
from tacex_dsrl.errors import UserError
from tacex_dsrl.rollout import ChunkRunner
from tacex_dsrl.types import ObservationSpec
from tacex_dsrl.vector import EnvPool


class SeedEnv:
    """Odd seeds succeed at step 30, even ones run to 45; the observation and reward follow the actions taken."""

    task_description = pf.TASK
    observation_space = gym.spaces.Dict({"state": gym.spaces.Box(-np.inf, np.inf, (8,))})
    action_space = gym.spaces.Box(-1.0, 1.0, (7,))

    def __init__(self) -> None:
        self.unwrapped, self.actions, self.requests = self, [], 0

    def reset(self, seed=None, options=None):
        self.t, self.seed, self.obs = 0, seed, pf.libero_observation(28, seed=seed)
        self.actions.append([])
        return self.obs, {"init_state_id": seed}

    def request_images(self):
        self.requests += 1

    def step(self, action):
        self.t += 1
        self.actions[-1].append(np.asarray(action))
        self.obs = {**self.obs, "state": self.obs["state"] + 0.01 * np.resize(action, 8)}
        success = self.seed % 2 == 1 and self.t >= 30
        return self.obs, float(np.tanh(action).sum()) + float(success), success, self.t >= 45, {"is_success": success}

    def close(self):
        pass


def seed_env(i: int) -> ChunkRunner:
    """Worker i's env (module level, so the pool can pickle it)."""
    return ChunkRunner(SeedEnv())


@pytest.fixture(scope="module")
def pi0():
    return pf.load_tiny("pi0")


def _head():
    spec = ObservationSpec(image_shape=(32, 32, 3), tactile_shape=(32, 64, 3), state_dim=8)
    return SteeringHead(spec, NoiseSpace("tiled", 50, 32), EncoderConfig(cnn_channels=(8,)), SACConfig(hidden=(16,)))


@pytest.mark.slow
@pytest.mark.parametrize("steered", [False, True])
def test_three_envs_give_the_episodes_one_env_gives(pi0, steered):
    head = _head() if steered else None
    cfg = EvalConfig(episodes=5, seed=10, query_frequency=20)
    one = SeedEnv()
    single = evaluate(pi0, one, cfg, head)
    with EnvPool(seed_env, 3) as pool:
        pooled = evaluate(pi0, pool, cfg, head)
        worker_actions = pool.call("get_attr", [("actions",)] * 3)
    assert [r.steps for r in single.results] == [45, 30, 45, 30, 45]
    for a, b in zip(single.results, pooled.results, strict=True):
        assert (a.success, a.steps, a.init_state_id) == (b.success, b.steps, b.init_state_id)
        assert a.episode_return == pytest.approx(b.episode_return, abs=1e-4)  # a batch of 3 rounds differently
    assert (pooled.successes, pooled.success_rate, pooled.success_stderr) == (
        single.successes,
        single.success_rate,
        single.success_stderr,
    )
    # rounds of 3: worker j ran episodes j and 3 + j; each episode's actions are those one env took
    ran = {0: worker_actions[0][0], 3: worker_actions[0][1], 1: worker_actions[1][0], 4: worker_actions[1][1]}
    ran[2] = worker_actions[2][0]
    assert len(worker_actions[2]) == 1  # the last round has 2 episodes: worker 2 waited
    for episode, actions in ran.items():
        np.testing.assert_allclose(np.stack(actions), np.stack(one.actions[episode]), atol=1e-5)
    if not steered:  # Gaussian noise: each episode draws its own, so episodes differ
        assert not np.allclose(np.stack(one.actions[0])[:20], np.stack(one.actions[2])[:20])
    assert pi0.instruction == pf.TASK  # read from worker 0's env


def test_num_envs_refusals_are_one_sentence(tmp_path, capsys):
    from app.evaluate import EvalRequest

    with pytest.raises(UserError, match=r"--num-envs must be an integer >= 1 .*got 0"):
        EvalRequest(policy="p", task="58", num_envs=0)
    with pytest.raises(UserError, match=r"--video records one episode in this process; drop --video or pass"):
        EvalRequest(policy="p", task="58", num_envs=2, video=tmp_path / "v.mp4")
    assert main(["eval", "--policy", "p", "--task", "58", "--num-envs", "2", "--video", str(tmp_path / "v.mp4")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--num-envs 1" in err[0]


def test_a_policy_that_acts_through_select_action_refuses_more_than_one_env(tmp_path, capsys):
    act = tmp_path / "act"
    assert main(["make-test-policy", "--type", "act", "--out", str(act)]) == 0
    capsys.readouterr()
    assert main(["eval", "--policy", str(act), "--task", "58", "--num-envs", "2", "--output", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "select_action one env at a time, so pass --num-envs 1" in err[0] and "(act)" in err[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
@pytest.mark.libero
@pytest.mark.render
def test_eval_on_task_58_with_two_envs_matches_one_env(tmp_path, capsys):
    policy = pf.checkpoint("pi0")
    common = ["--policy", str(policy), "--task", "58", "--episodes", "3", "--seed", "4", "--max-episode-steps", "30"]
    common += ["--tactile-noise", "gaussian=0.01", "--max-contact-force", "20"]  # built in every worker
    with pf.shrunk_pi0():
        assert main(["eval", *common, "--output", str(tmp_path / "one.json")]) == 0
        assert main(["eval", *common, "--num-envs", "2", "--output", str(tmp_path / "two.json")]) == 0
    one, two = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("one", "two"))
    assert len(one["results"]) == len(two["results"]) == 3
    init_states = [r["init_state_id"] for r in one["results"]]
    assert len(set(init_states)) > 1  # the episodes' seeds pick different LIBERO init states
    for a, b in zip(one["results"], two["results"], strict=True):
        assert (a["init_state_id"], a["steps"], a["success"]) == (b["init_state_id"], b["steps"], b["success"])
        assert a["episode_return"] == pytest.approx(b["episode_return"], abs=1e-6)
    for key in ("episodes", "successes", "success_rate", "success_stderr", "task", "query_frequency", "tactile_noise"):
        assert one[key] == two[key], key
    # the force cap's statistics, gathered from both workers: every episode and step, each episode's peak
    assert two["safety"]["episodes"] == one["safety"]["episodes"] == 3
    assert two["safety"]["steps"] == one["safety"]["steps"] == sum(r["steps"] for r in one["results"])
    assert sorted(two["safety"]["peak_force"]) == pytest.approx(sorted(one["safety"]["peak_force"]), abs=1e-6)
