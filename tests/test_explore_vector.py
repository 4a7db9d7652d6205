"""Exploration over an EnvPool (--num-envs N): episode rounds, seeding, updates during env steps, exact resume."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest
import torch

pytest.importorskip("mujoco")

from test_vector_pool import scene_env  # noqa: E402  (a light module: the workers import it fast)

from cli.main import main  # noqa: E402
from tacex_dsrl import explore_experiment as ex  # noqa: E402
from tacex_dsrl.config import DynamicsConfig, EncoderConfig, LearnerConfig, SACConfig, TrainConfig  # noqa: E402
from tacex_dsrl.errors import UserError  # noqa: E402
from tacex_dsrl.exploration import make_buffer, read_log, run_exploration, spec_of  # noqa: E402
from tacex_dsrl.learner import MaxInfoSACLearner  # noqa: E402
from tacex_dsrl.replay import ReplayBuffer  # noqa: E402
from tacex_dsrl.vector import EnvPool, worker_seed  # noqa: E402
from tacex_dsrl.weights import parse_weights  # noqa: E402

CFG = LearnerConfig(
    encoder=EncoderConfig(frozen=True, frozen_dim=8),
    sac=SACConfig(hidden=(16, 16)),
    dynamics=DynamicsConfig(num_members=3, hidden=(16,), bonus="intrinsic"),
    train=TrainConfig(batch_size=16, discount=0.99, utd=1, warmup_steps=20, query_frequency=1),
)
N, SEED = 2, 3
EPISODE = 10  # test_vector_pool.SCENE_EPISODE
STEPS, EVERY = 90, 30  # rounds of N * EPISODE = 20 steps: checkpoints at 40, 60 and 80; the last round is cut at 90


def _run(ckpt, die_after=None, n=N, steps=STEPS, spy=None, learn=True):
    torch.manual_seed(0)
    with EnvPool(functools.partial(scene_env, SEED, die_after=die_after), n) as pool:
        spec = spec_of(pool.observation_space, ("tactile", "state"))
        learner = MaxInfoSACLearner(spec, 4, parse_weights("0,1,0"), CFG) if learn else None
        if spy is not None:
            update = learner.update
            learner.update = lambda batch, bonus=True: (spy.append(pool._pending), update(batch, bonus))[1]
        buffer = make_buffer(spec, 4, 1, steps, seed=0)
        log = run_exploration(
            pool,
            learner,
            buffer,
            steps,
            CFG.train,
            seed=SEED,
            checkpoint_dir=ckpt,
            checkpoint_every=EVERY,
            log_every=20,
        )
    return learner, buffer, log


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    """The uninterrupted N-env run (every update recorded with what the pool was doing meanwhile)."""
    spy: list = []
    return (*_run(tmp_path_factory.mktemp("twin") / "ckpt", spy=spy), spy)


@pytest.fixture(scope="module")
def random_run(tmp_path_factory):
    """An N-env run of random actions (no learner)."""
    return _run(tmp_path_factory.mktemp("random") / "ckpt", learn=False)


@pytest.mark.slow
def test_a_stopped_n_env_run_resumes_to_its_uninterrupted_twin(twin, tmp_path):
    twin_learner, twin_buffer, twin_log, _ = twin
    with pytest.raises(RuntimeError, match="env worker 0 failed: stopped for the test"):
        _run(tmp_path / "ckpt", die_after=35)  # each env dies at its 36th step: at 70, in the round after 60's
    state = json.loads((tmp_path / "ckpt" / "state.json").read_text())
    assert state["step"] == 60 and state["num_envs"] == N and len(state["env_rng"]) == N
    with pytest.raises(UserError, match="written with --num-envs 2, this run has 3"):
        _run(tmp_path / "ckpt", n=3)
    learner, buffer, log = _run(tmp_path / "ckpt")
    for name, array in twin_buffer.fields.items():
        np.testing.assert_array_equal(array, buffer.fields[name], err_msg=name)
    probe = twin_buffer.sample(8)
    assert torch.equal(twin_learner.act(probe.obs, deterministic=True), learner.act(probe.obs, deterministic=True))
    assert log.grad_steps == twin_log.grad_steps and log.history == twin_log.history
    assert log.info == twin_log.info


def test_rounds_store_whole_episodes_env_by_env(random_run):
    _, buffer, log = random_run
    assert len(buffer) == STEPS and log.grad_steps == 0
    starts = np.flatnonzero(log.episode_starts)
    # full rounds hold N whole episodes, one after the other; the cut last round 2 shorter ones (5 steps each)
    assert starts.tolist() == [0, 10, 20, 30, 40, 50, 60, 70, 80, 85]
    obs, nxt = buffer.fields["obs/state"][:STEPS], buffer.fields["next_obs/state"][:STEPS]
    within = np.setdiff1d(np.arange(1, STEPS), starts)
    np.testing.assert_array_equal(obs[within], nxt[within - 1])  # each episode is one env's chain of steps
    assert not np.array_equal(obs[starts[0]], obs[starts[1]])  # the two envs start apart
    assert not (log.pad_contact & ~log.touched).any()


def test_each_env_is_seeded_from_the_run_seed(random_run):
    _, buffer, _ = random_run
    for i, start in enumerate((0, EPISODE)):
        env = scene_env(SEED, i)
        obs, _ = env.reset(seed=worker_seed(SEED, i))
        env.close()
        np.testing.assert_array_equal(buffer.fields["obs/state"][start], obs["state"])
    assert worker_seed(SEED, 1) == SEED * 1000 + 1


@pytest.mark.slow
def test_updates_keep_the_utd_ratio_and_run_while_the_envs_step(twin):
    _, _, log, spy = twin
    # from the vector step that starts with the warm-up collected, N * utd updates per vector step
    assert log.grad_steps == (STEPS - CFG.train.warmup_steps) * CFG.train.utd
    assert len(spy) == log.grad_steps and all(p is not None and p[0] == "step" for p in spy)
    assert len(log.history) == (STEPS - CFG.train.warmup_steps) // 20


def test_a_checkpoint_is_resumed_only_with_its_number_of_envs(tmp_path):
    (tmp_path / "ckpt").mkdir()
    (tmp_path / "ckpt" / "state.json").write_text(json.dumps({"num_envs": 2}))  # read before anything else
    env = scene_env(SEED, 0)
    spec = spec_of(env.observation_space, ("tactile", "state"))
    try:
        with pytest.raises(UserError, match="written with --num-envs 2, this run has 1"):
            run_exploration(
                env,
                None,
                make_buffer(spec, 4, 1, STEPS),
                STEPS,
                CFG.train,
                checkpoint_dir=tmp_path / "ckpt",
                checkpoint_every=EVERY,
            )
    finally:
        env.close()


@pytest.mark.slow
def test_explore_num_envs_runs_and_refuses_a_resume_with_another_n(tmp_path, capsys):
    args = ["explore", "--variants", "random", "--seeds", "0", "--steps", "70", "--out", str(tmp_path)]
    assert main([*args, "--num-envs", "2"]) == 0
    out = ex.run_dir(tmp_path, "single", "random", 0)
    saved = json.loads((out / "explore.json").read_text())
    assert saved["num_envs"] == 2 and saved["steps"] == 70 and saved["objects"]
    log = read_log(ReplayBuffer.load(out / "buffer.safetensors"))
    assert len(log.episode_starts) == 70 and log.episode_starts[[0, 30, 60]].all()  # the short preset: 30 steps
    # a stopped run (its checkpoint left behind) resumes only with its own --num-envs
    (out / "explore.json").unlink()
    (out / "checkpoint").mkdir()
    (out / "checkpoint" / "state.json").write_text(json.dumps({"num_envs": 2}))
    capsys.readouterr()
    assert main([*args, "--resume"]) == 2
    err = capsys.readouterr().err
    assert "written with --num-envs 2, not 1" in err and len(err.strip().splitlines()) == 1
    assert main([*args, "--num-envs", "0"]) == 2
    assert "num_envs must be an integer from 1 to 1000, got 0" in capsys.readouterr().err


@pytest.mark.slow
def test_an_n_env_run_behind_a_noisy_capped_sensor_reports_the_safety_of_all_envs(tmp_path):
    from app.explore import Selection, explore

    chosen = Selection(
        preset="short",
        variants=("random",),
        seeds=(1,),
        steps=70,
        out=tmp_path,
        num_envs=2,
        tactile_noise="gaussian=0.05",
        max_contact_force=20.0,
    )
    explore(chosen, report=lambda line: None)
    out = ex.run_dir(tmp_path, "single", "random", 1)
    saved = json.loads((out / "explore.json").read_text())
    # two envs: a round of two 30-step episodes, then the last 10 steps as two 5-step ones
    assert saved["safety"]["steps"] == 70 and saved["safety"]["episodes"] == 4
    assert len(saved["safety"]["peak_force"]) == 4 and saved["max_contact_force"] == 20.0
    tactile = ReplayBuffer.load(out / "buffer.safetensors").fields["obs/tactile"]
    assert (tactile != 0).mean() > 0.5  # the workers' envs are behind the noise
