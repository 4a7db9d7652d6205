"""Exploration loop, buffer extras, relabelling and offline training on a frozen buffer."""

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from tacex_dsrl import explore_experiment as ex
from tacex_dsrl.errors import UserError
from tacex_dsrl.exploration import make_buffer, run_exploration, spec_of
from tacex_dsrl.learner import SACLearner
from tacex_dsrl.offline import FrozenBuffer, relabel, train_offline
from tacex_dsrl.replay import ReplayBuffer

TINY = dataclasses.replace(
    ex.cpu_learner_config(),
    train=dataclasses.replace(ex.cpu_learner_config().train, batch_size=8, warmup_steps=10),
)


class PointEnv(gym.Env):
    """A 2-object stand-in: state is a 2-d point; object i is 'touched' when the point is in its half-plane."""

    def __init__(self, horizon: int = 10):
        self.observation_space = spaces.Dict(
            {"tactile": spaces.Box(-1, 1, (2, 2, 3), np.float32), "state": spaces.Box(-1, 1, (2,), np.float32)}
        )
        self.action_space = spaces.Box(-1, 1, (4,), np.float32)
        self.object_names = ("a", "b")
        self.horizon, self.steps, self.infos = horizon, 0, []

    def _obs(self):
        return {"tactile": np.full((2, 2, 3), self.p[0], np.float32), "state": self.p.astype(np.float32)}

    def reset(self, *, seed=None, options=None):
        self.p, self.t = np.zeros(2), 0
        return self._obs(), {}

    def step(self, action):
        self.steps += 1
        self.t += 1
        self.p = np.clip(self.p + 0.3 * np.asarray(action[:2]), -1, 1)
        pos = np.array([[self.p[0], self.p[1], 0.0], [0.0, 0.0, 0.0]], np.float32)
        touched = np.array([self.p[0] > 0.5, self.p[0] < -0.5])
        info = {
            "touched": touched,
            "pad_contact": touched & (self.p[1] > 0),
            "grasped": np.array([self.p[1] > 0.8, False]),
            "object_pos": pos,
            "task_reward": float(self.p[0] > 0.5),
        }
        self.infos.append(info)
        return self._obs(), info["task_reward"], False, self.t >= self.horizon, info

    def close(self):
        pass


def _explored_buffer(steps=60, reward="none"):
    env = PointEnv()
    spec = spec_of(env.observation_space)
    buf = make_buffer(spec, 4, 2, steps, seed=0)
    learner = SACLearner(spec, 4, TINY)
    log = run_exploration(env, learner, buf, steps, TINY.train, seed=0, reward=reward)
    return buf, log, env


def test_reward_free_exploration_stores_zero_rewards_and_the_extras():
    buf, log, env = _explored_buffer()
    assert len(buf) == 60 and env.steps == 60
    assert log.grad_steps == 51  # steps 10..60: from the transition that completes the 10-step warm-up on
    np.testing.assert_array_equal(buf.fields["rewards"][:60], 0.0)
    assert log.task_rewards.sum() > 0, "the env did report task reward; the loop must not store it"
    np.testing.assert_array_equal(buf.extra("touched").astype(bool), log.touched)
    np.testing.assert_array_equal(buf.extra("pad_contact").astype(bool), log.pad_contact)
    # the log is the env's own per-step flags, in order
    for flag in ("pad_contact", "touched", "grasped"):
        np.testing.assert_array_equal(getattr(log, flag), np.stack([i[flag] for i in env.infos]), err_msg=flag)
    assert log.touched.any() and not (log.pad_contact & ~log.touched).any()
    assert buf.extra("next_object_pos").shape == (60, 2, 3)
    assert log.episode_starts[[0, 10, 20]].all() and log.episode_starts.sum() == 6
    task_buf, task_log, _ = _explored_buffer(reward="task")
    np.testing.assert_allclose(task_buf.fields["rewards"][:60], task_log.task_rewards)


def test_extras_survive_save_and_load(tmp_path):
    buf, _, _ = _explored_buffer(steps=20)
    buf.save(tmp_path / "b.safetensors")
    back = ReplayBuffer.load(tmp_path / "b.safetensors")
    assert back.extras == buf.extras
    for name in buf.extras:
        np.testing.assert_array_equal(back.extra(name), buf.extra(name))
    with pytest.raises(ValueError, match="extras"):
        back.add(
            {"tactile": np.zeros((2, 2, 3)), "state": np.zeros(2)},
            np.zeros(4),
            0.0,
            0.99,
            False,
            {"tactile": np.zeros((2, 2, 3)), "state": np.zeros(2)},
        )


def test_relabel_changes_only_rewards():
    buf, log, _ = _explored_buffer()
    reward_fn = lambda pos: (pos[:, 0, 0] > 0.5).astype(np.float32)  # noqa: E731
    out = relabel(buf, reward_fn)
    expected = (buf.extra("next_object_pos")[:, 0, 0] > 0.5).astype(np.float32)
    assert expected.sum() > 0
    np.testing.assert_array_equal(out.fields["rewards"][:60], expected)
    np.testing.assert_array_equal(buf.fields["rewards"][:60], 0.0, err_msg="the source buffer is left as it was")
    for key in buf.fields:
        if key != "rewards":
            np.testing.assert_array_equal(out.fields[key], buf.fields[key], err_msg=key)
    with pytest.raises(ValueError, match="shape"):
        relabel(buf, lambda pos: np.zeros(3))


def test_offline_training_reads_the_frozen_buffer_and_only_its_evaluation_steps_an_env():
    buf, _, _ = _explored_buffer()
    relabelled = relabel(buf, lambda pos: (pos[:, 0, 0] > 0.5).astype(np.float32))
    snapshot = {k: v.copy() for k, v in relabelled.fields.items()}
    frozen = FrozenBuffer(relabelled)
    with pytest.raises(RuntimeError, match="frozen"):
        frozen.add()
    with pytest.raises(ValueError):
        relabelled.fields["rewards"][0] = 1.0
    eval_env = PointEnv()
    learner = SACLearner(frozen.spec, 4, TINY)
    log = train_offline(
        learner,
        frozen,
        updates=25,
        batch_size=8,
        eval_every=10,
        evaluate=lambda lrn: ex.evaluate_policy(eval_env, lrn, episodes=1),
    )
    assert learner.num_updates == 25 and log.eval_updates == [10, 20, 25]
    assert eval_env.steps == 3 * eval_env.horizon, "the evaluation episodes are the only env steps"
    assert log.final_return == pytest.approx(np.mean(log.eval_returns))
    for k, v in snapshot.items():
        np.testing.assert_array_equal(relabelled.fields[k], v, err_msg=k)


@pytest.mark.parametrize("kind", ["iql", "sac"])
def test_the_offline_phase_builds_its_learner_and_standardizes_the_state_by_the_buffer(kind):
    from tacex_dsrl.learner import IQLLearner

    buf, _, _ = _explored_buffer()
    frozen = FrozenBuffer(relabel(buf, lambda pos: (pos[:, 0, 0] > 0.5).astype(np.float32)))
    cfg = ex.ExperimentConfig(
        scenes=("point",), offline_learner=kind, offline_updates=4, eval_every=2, eval_episodes=1, learner=TINY
    )
    learner, log = ex.train_offline_policy(frozen, PointEnv(), 0, cfg)
    assert type(learner) is (IQLLearner if kind == "iql" else SACLearner)
    assert learner.num_updates == 4 and log.eval_updates == [2, 4]
    states = buf.fields["obs/state"][:60]
    np.testing.assert_allclose(learner.encoder.state_mean.numpy(), states.mean(0), rtol=1e-5)
    np.testing.assert_allclose(learner.encoder.state_std.numpy(), np.maximum(states.std(0), 1e-3), rtol=1e-5)
    with pytest.raises(UserError, match="unknown offline learner 'bc'; accepted: iql, sac"):
        dataclasses.replace(cfg, offline_learner="bc")


def test_short_exploration_run_writes_buffer_metrics_and_plot(tmp_path):
    cfg = ex.ExperimentConfig(
        scenes=("point",),
        variants=("0,1,0",),
        seeds=(0,),
        steps=40,
        curve_window=10,
        offline_updates=6,
        eval_every=2,
        learner=TINY,
    )
    out = ex.run_dir(tmp_path, "point", "0,1,0", 0)
    result = ex.explore_run(PointEnv(), "point", "0,1,0", 0, cfg, out)
    assert (out / "buffer.safetensors").exists() and not (out / "checkpoint").exists()
    saved = json.loads((out / "explore.json").read_text())
    assert saved["pad_contact_frequency"] == result["pad_contact_frequency"] and len(saved["pad_contact_curve"]) == 4
    assert saved["pad_contact_frequency_all"] == pytest.approx(
        np.mean(np.any(ReplayBuffer.load(out / "buffer.safetensors").extra("pad_contact") > 0.5, axis=1))
    )
    assert set(saved["diagnostics"]) >= {"n_contact", "n_free"}
    assert len(ReplayBuffer.load(out / "buffer.safetensors")) == 40
    offline = ex.offline_run(PointEnv(), lambda pos: pos[:, 0, 0] * 0 + 1.0, "point", 0, cfg, out)
    assert offline["relabelled_reward_sum"] == 40.0 and len(offline["eval_returns"]) == 3
    from tacex_dsrl.plots import plot_all

    summary = ex.summarize(tmp_path, cfg)
    paths = plot_all(summary, tmp_path, cfg.curve_window)
    assert {p.name for p in paths} >= {
        "point_pad_contact.png",
        "point_offline_return.png",
        "point_effective_objects.png",
    }
    assert all(p.stat().st_size > 1000 for p in paths)
    assert "0,1,0" in (tmp_path / "table.md").read_text()


def test_unknown_variant_is_refused_with_the_accepted_ones():
    with pytest.raises(ValueError, match="random, drq"):
        ex.check_variants(["0,1,0", "curious"])
