"""DSRL training with ``num_envs`` > 1: N env workers, one batched decode per query, episode rounds, exact resume."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import torch

from policies.dsrl import make_variant
from policies.noise import NoiseSpace
from tacex_dsrl.checkpoint import load_tensors
from tacex_dsrl.config import DynamicsConfig, EncoderConfig, LearnerConfig, SACConfig, TrainConfig
from tacex_dsrl.dsrl import DSRLConfig, RunDir, episode_seed, train_dsrl
from tacex_dsrl.errors import UserError
from tacex_dsrl.rollout import ChunkRunner
from tacex_dsrl.vector import EnvPool

SMALL = LearnerConfig(
    encoder=EncoderConfig(cnn_channels=(4,), visual_latent_dim=4),
    sac=SACConfig(hidden=(8,)),
    dynamics=DynamicsConfig(num_members=2, hidden=(8,)),
    train=TrainConfig(batch_size=8, utd=2, warmup_steps=40),
)
# two envs; an episode ends at step 25, 35 or 45 (by its seed), so in most rounds one env waits for the other
RUN = DSRLConfig(
    total_env_steps=240,
    eval_every=100,
    eval_episodes=3,
    checkpoint_every=60,
    replay_capacity=200,
    image_size=16,
    seed=3,
    num_envs=2,
)


class SeededEnv:
    """A fast task: a 16x16 image of the step of its last render, a seeded state, success at a seeded step."""

    observation_space = gym.spaces.Dict({"state": gym.spaces.Box(-np.inf, np.inf, (8,))})
    action_space = gym.spaces.Box(-1.0, 1.0, (7,))

    def __init__(self) -> None:
        self.unwrapped, self.task_description, self.seeds = self, "touch the cube", []

    def _obs(self):
        return {"image": np.full((16, 16, 3), self.rendered_at, np.uint8), "state": self.start + self.steps / 10}

    def reset(self, seed=None, options=None):
        self.seeds.append(seed)
        rng = np.random.default_rng(seed)
        self.start = rng.normal(size=8).astype(np.float32)
        self.end_at = int(25 + 10 * rng.integers(3))
        self.steps, self.rendered_at, self.requested = 0, 0, False
        return self._obs(), {"init_state_id": self.end_at}

    def request_images(self):
        self.requested = True

    def render_images(self):
        self.rendered_at, self.requested = self.steps, False
        return {"image": np.full((16, 16, 3), self.rendered_at, np.uint8)}

    def step(self, action):
        self.steps += 1
        if self.requested:
            self.render_images()
        terminated = self.steps >= self.end_at
        reward = float(np.tanh(np.asarray(action)[:3] + self.start[:3]).sum())
        return self._obs(), reward, terminated, False, {"is_success": terminated and self.start[0] > 0}

    def close(self):
        pass


def seeded_env(i: int) -> ChunkRunner:
    """Worker i's env (module level, so the pool can pickle it)."""
    return ChunkRunner(SeededEnv())


class Decoder:
    """Turns noise into actions directly; records the batch size of every decode."""

    policy = SimpleNamespace(config=SimpleNamespace(image_features={}))

    def __init__(self, crash_at: int | None = None) -> None:
        self.batches: list[int] = []
        self.instruction, self.crash_at = "", crash_at

    def noise_space(self, kind: str = "tiled", magnitude: float = 1.0) -> NoiseSpace:
        return NoiseSpace(kind, 50, 32, magnitude)

    def decode(self, obs, noise):
        assert np.asarray(obs["state"]).reshape(-1, 8).shape[0] == noise.shape[0]  # one observation per noise
        self.batches.append(noise.shape[0])
        if len(self.batches) == self.crash_at:
            raise KeyboardInterrupt  # the run is stopped in the middle of a round
        return torch.tanh(noise[..., :7])


def _train(run_dir: Path, cfg: DSRLConfig = RUN, resume: bool = False, crash_at: int | None = None):
    decoder = Decoder(crash_at)
    with EnvPool(seeded_env, cfg.num_envs) as pool:
        learner, state = train_dsrl(
            pool, decoder, decoder.noise_space(), make_variant("dsrl-sac"), SMALL, cfg, run_dir, resume, False
        )
        seeds = pool.call("get_attr", [("seeds",)] * pool.n)
    return learner, state, decoder, seeds


def _tensors(run_dir: Path, step: int, name: str = "learner") -> dict[str, torch.Tensor]:
    ckpt = RunDir(run_dir).latest() if step < 0 else run_dir / "checkpoints" / f"step_{step:09d}"
    return load_tensors(ckpt / f"{name}.safetensors")[0]


def _records(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """An uninterrupted two-env run."""
    out = tmp_path_factory.mktemp("full")
    _, state, decoder, seeds = _train(out)
    return out, state, decoder, seeds


@pytest.mark.slow
def test_two_envs_run_in_rounds_with_one_batched_decode_per_query_and_the_utd_kept(full):
    out, state, decoder, seeds = full
    assert state.env_step >= RUN.total_env_steps and state.episode % 2 == 0
    # env j of round k runs training episode 2k + j (env 0 also gave the shapes with episode 0's seed)
    rounds = state.episode // 2
    train = [[s for s in env_seeds if s < 1_000_000_000] for env_seeds in seeds]
    assert train[0] == [episode_seed(RUN.seed, 0)] + [episode_seed(RUN.seed, 2 * k) for k in range(rounds)]
    assert train[1] == [episode_seed(RUN.seed, 2 * k + 1) for k in range(rounds)]
    assert 2 in decoder.batches and set(decoder.batches) <= {1, 2}  # both envs' queries decoded together
    episodes = [r for r in _records(out) if r["kind"] == "episode"]
    assert sorted(r["episode"] for r in episodes) == list(range(1, state.episode + 1))
    assert {r["env"] for r in episodes} == {0, 1}
    steps = [r["env_step"] for r in episodes]
    assert steps == sorted(steps) and steps[-1] == state.env_step
    # the first step runs two 20-step chunks and the second completes the 40-step warm-up: from that
    # transition on, every transition earned utd updates, the ratio one env keeps
    assert state.updates == SMALL.train.utd * (state.transitions - 1)
    evals = [r for r in _records(out) if r["kind"] == "eval"]
    assert evals[0]["env_step"] == 0 and len(evals) >= 3 and all(e["episodes"] == 3 for e in evals)
    base = [r for r in _records(out) if r["kind"] == "base"]
    assert len(base) == 1 and base[0]["episodes"] == 3


@pytest.mark.slow
def test_a_two_env_run_stopped_mid_round_and_resumed_equals_its_uninterrupted_twin(full, tmp_path):
    out, state, decoder, _ = full
    stopped = tmp_path / "stopped"
    with pytest.raises(KeyboardInterrupt):
        _train(stopped, crash_at=len(decoder.batches) * 2 // 3)
    ckpt = RunDir(stopped).latest()
    assert ckpt is not None and 0 < int(ckpt.name.split("_")[1]) < state.env_step
    logged = [r["env_step"] for r in _records(stopped)]
    assert max(logged) > int(ckpt.name.split("_")[1])  # lines past the checkpoint, dropped on resume
    done = json.loads((ckpt / "state.json").read_text())["episode"]
    _, resumed, _, seeds = _train(stopped, resume=True)
    assert dataclasses.asdict(resumed) == dataclasses.asdict(state)
    assert (stopped / "metrics.jsonl").read_text() == (out / "metrics.jsonl").read_text()
    for name in ("learner", "replay", "rng"):
        ours, theirs = _tensors(stopped, state.env_step, name), _tensors(out, state.env_step, name)
        assert ours.keys() == theirs.keys()
        for key in theirs:
            assert torch.equal(ours[key], theirs[key]), (name, key)
    # the resumed run restarted at a round start: env 1 reset with that round's second episode seed first
    assert [s for s in seeds[1] if s < 1_000_000_000][0] == episode_seed(RUN.seed, done + 1)


@pytest.mark.slow
def test_a_run_killed_mid_round_resumes_from_the_last_round_end_and_repeats_the_twin(full, tmp_path):
    out, state, _, _ = full
    killed = tmp_path / "killed"
    shutil.copytree(out, killed)
    ckpts = RunDir(killed).complete()
    newest, older = ckpts[0], ckpts[1]
    shutil.rmtree(newest)  # killed after older's round: metrics.jsonl already holds later lines
    (killed / "checkpoints" / "latest.json").write_text(json.dumps({"checkpoint": older.name}))
    _, resumed, _, _ = _train(killed, resume=True)
    assert dataclasses.asdict(resumed) == dataclasses.asdict(state)
    assert (killed / "metrics.jsonl").read_text() == (out / "metrics.jsonl").read_text()
    ours, theirs = _tensors(killed, state.env_step), _tensors(out, state.env_step)
    assert all(torch.equal(ours[k], theirs[k]) for k in theirs)


def test_train_dsrl_refuses_an_env_that_does_not_match_num_envs(tmp_path):
    decoder = Decoder()
    with pytest.raises(UserError, match=r"num_envs=2 needs an EnvPool of 2 ChunkRunner envs, got one env"):
        train_dsrl(SeededEnv(), decoder, decoder.noise_space(), make_variant("dsrl-sac"), SMALL, RUN, tmp_path)


@pytest.mark.slow
def test_train_dsrl_refuses_a_pool_of_another_size(tmp_path):
    decoder = Decoder()
    with EnvPool(seeded_env, 1) as pool, pytest.raises(UserError, match=r"num_envs=2 .* got an EnvPool of 1"):
        train_dsrl(pool, decoder, decoder.noise_space(), make_variant("dsrl-sac"), SMALL, RUN, tmp_path)


@pytest.mark.parametrize("bad", [0, -1])
def test_num_envs_below_one_is_one_sentence(bad):
    with pytest.raises(UserError, match=rf"--num-envs must be an integer >= 1 .*got {bad}"):
        dataclasses.replace(RUN, num_envs=bad)


@pytest.fixture
def fake_task(monkeypatch):
    """``app.train.train`` on SeededEnv workers and Decoder instead of LIBERO and a VLA."""
    import app.train
    import policies.vla
    import tasks

    monkeypatch.setattr(policies.vla, "load_decoder", lambda *args, **kwargs: Decoder())
    monkeypatch.setattr(tasks, "make_env", lambda *args, **kwargs: SeededEnv())
    monkeypatch.setattr(app.train, "open_pool", lambda n, **kwargs: EnvPool(seeded_env, n))


def _app(out: Path, variant: str = "dsrl-sac", resume: bool = False, **run):
    from app.train import TrainRequest, train

    req = TrainRequest(task="58", variant=variant, policy="/fake/pi0", out=str(out), resume=resume)
    learner = SMALL if variant not in ("dsrl-ppo", "dppo") else LearnerConfig()
    return train(req, learner, dataclasses.replace(RUN, total_env_steps=120, **run), progress=False)


@pytest.mark.slow
def test_app_train_with_two_envs_writes_the_run_and_ppo_variants_refuse_in_one_sentence(fake_task, tmp_path):
    summary = _app(tmp_path / "run")
    assert summary["env_steps"] >= 120 and summary["gradient_steps"] > 0
    assert json.loads((tmp_path / "run" / "config.json").read_text())["run"]["num_envs"] == 2
    assert (tmp_path / "run" / "steering_head" / "model.safetensors").is_file()
    for variant in ("dsrl-ppo", "dppo"):
        with pytest.raises(UserError) as err:
            _app(tmp_path / variant, variant)
        assert "\n" not in str(err.value) and "pass --num-envs 1" in str(err.value) and variant in str(err.value)
        assert not (tmp_path / variant).exists()


@pytest.mark.slow
def test_a_run_written_before_num_envs_existed_resumes_as_one_env(fake_task, tmp_path):
    out = tmp_path / "run"
    _app(out, num_envs=1)
    config = json.loads((out / "config.json").read_text())
    del config["run"]["num_envs"]
    (out / "config.json").write_text(json.dumps(config))
    assert _app(out, resume=True, num_envs=1)["env_steps"] == 120  # accepted: the missing field means one env
    with pytest.raises(UserError, match=r"another config \(differs in run\.num_envs\)"):
        _app(out, resume=True, num_envs=2)


def test_cli_train_refuses_zero_envs_in_one_sentence(capsys):
    from cli.main import main

    assert main(["train", "--task", "58", "--num-envs", "0", "--steps", "10"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--num-envs must be an integer >= 1" in err[0]


# -- the real thing: tacex-dsrl train --num-envs 2 on task 58 with the small π0, killed and resumed ---------------

ROOT = Path(__file__).resolve().parents[1]
CLI = (
    "import sys; from policies import tiny as pf; from cli.main import main; "
    "ctx = pf.shrunk_pi0(); ctx.__enter__(); sys.exit(main(sys.argv[1:]))"
)


def _cli_args(out: Path) -> list[str]:
    from policies import tiny as pf

    # 40-step episodes, two envs: rounds of 80 env steps, a checkpoint at each round's end
    return [
        "train",
        "--task",
        "58",
        "--variant",
        "dsrl-sac",
        "--policy",
        str(pf.checkpoint("pi0")),
        *("--steps", "160", "--eval-every", "80", "--eval-episodes", "2", "--checkpoint-every", "80"),
        *("--max-episode-steps", "40", "--batch-size", "8", "--utd", "2", "--warmup", "20", "--seed", "3"),
        *("--num-envs", "2", "--no-progress", "--out", str(out)),
    ]


def _cli(args: list[str]):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-c", CLI, *args], cwd=ROOT, capture_output=True, text=True, timeout=1500)


@pytest.mark.slow
@pytest.mark.libero
@pytest.mark.render
def test_cli_train_with_two_envs_on_task_58_killed_and_resumed_equals_its_uninterrupted_twin(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    reference = tmp_path / "reference"
    done = _cli(_cli_args(reference))
    assert done.returncode == 0, done.stderr[-2000:]
    figures = json.loads(done.stdout.strip().splitlines()[0])
    assert figures["env_steps"] == 160 and figures["gradient_steps"] == 2 * 8  # 8 chunks, the first completes warm-up
    assert json.loads((reference / "config.json").read_text())["run"]["num_envs"] == 2
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-c", CLI, *_cli_args(out)], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    pointer, deadline = out / "checkpoints" / "latest.json", time.time() + 900
    while time.time() < deadline and proc.poll() is None and not pointer.is_file():
        time.sleep(0.1)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)  # a real kill, mid-run; the env workers go with their parent
    proc.wait()
    assert not (out / "summary.json").exists()
    resumed = _cli(["train", "--resume", str(out), *_cli_args(out)[1:-2]])
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    ours, theirs = (json.loads((d / "summary.json").read_text()) for d in (out, reference))
    assert ours["evals"] == theirs["evals"] and ours["gradient_steps"] == theirs["gradient_steps"]
    assert (out / "metrics.jsonl").read_text() == (reference / "metrics.jsonl").read_text()
    a, b = (_tensors(d, 160) for d in (out, reference))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
