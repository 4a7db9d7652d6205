"""``tacex-dsrl train --variant dsrl-ppo``: a short run on task 58 with the small π0, its files, a real kill and
``--resume``, the steering head it exports, and bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from app.ppo import steering_head
from cli.main import main
from policies import tiny as pf
from policies.noise import NoiseSpace
from tacex_dsrl.checkpoint import load_tensors
from tacex_dsrl.config import EncoderConfig
from tacex_dsrl.ppo import PPOConfig, PPOLearner
from tacex_dsrl.types import ObservationSpec

ROOT = Path(__file__).resolve().parents[1]
CLI = (
    "import sys; from policies import tiny as pf; from cli.main import main; "
    "ctx = pf.shrunk_pi0(); ctx.__enter__(); sys.exit(main(sys.argv[1:]))"
)


def _run_cli(args, timeout=600):
    return subprocess.run([sys.executable, "-c", CLI, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def _train_args(out: Path, steps: int = 240):
    # 60-step episodes (3 queries of 20), 4-query rollouts (80 env steps): the second episode crosses the first
    # rollout end, where the evaluation and checkpoint at 80 cut it
    return [
        "train",
        "--task",
        "58",
        "--variant",
        "dsrl-ppo",
        "--policy",
        str(pf.checkpoint("pi0")),
        "--steps",
        str(steps),
        "--eval-every",
        "80",
        "--eval-episodes",
        "1",
        "--checkpoint-every",
        "80",
        "--max-episode-steps",
        "60",
        "--rollout-queries",
        "4",
        "--seed",
        "3",
        "--no-progress",
        "--device",
        "cpu",
        "--out",
        str(out),
    ]


def _records(out: Path) -> list[dict]:
    return [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo-uninterrupted") / "run"
    done = _run_cli(_train_args(out))
    assert done.returncode == 0, done.stderr[-3000:]
    return out, done


@pytest.mark.slow
@pytest.mark.libero
@pytest.mark.render
def test_a_short_dsrl_ppo_run_writes_every_output(finished_run):
    out, done = finished_run
    figures = json.loads(done.stdout.strip().splitlines()[0])
    assert figures["env_steps"] == 240 and figures["gradient_steps"] == 3  # three PPO updates, one per rollout
    config = json.loads((out / "config.json").read_text())
    assert config["variant"]["variant"] == "dsrl-ppo" and config["request"]["weights"] is None
    assert config["learner"]["queries_per_rollout"] == 4 and config["learner"]["clip"] == 0.2
    assert config["run"]["query_frequency"] == 20 and config["run"]["eval_every"] == 80
    records = _records(out)
    (base,) = [r for r in records if r["kind"] == "base"]
    evals = [r for r in records if r["kind"] == "eval"]
    assert [e["env_step"] for e in evals] == [0, 80, 160, 240]
    episodes = [r for r in records if r["kind"] == "episode"]
    # episode 1 ends at 60 (time limit); episode 2 is cut at the rollout end 80; episode 3 runs 80..140, ...
    assert [(r["env_step"], r["episode"], r.get("cut", False)) for r in episodes] == [
        (60, 1, False),
        (80, 2, True),
        (140, 3, False),
        (160, 4, True),
        (220, 5, False),
        (240, 6, True),
    ]
    assert [r["env_step"] for r in records if r["kind"] == "update"] == [80, 160, 240]
    summary = json.loads((out / "summary.json").read_text())
    assert 0 <= summary["final_return"] <= 1 and 0 <= summary["normalized_auc"] <= 1
    assert summary["base_success_rate"] == base["success_rate"]
    assert [e["success_rate"] for e in summary["evals"]] == [e["success_rate"] for e in evals]
    ckpt = out / "checkpoints" / json.loads((out / "checkpoints" / "latest.json").read_text())["checkpoint"]
    assert ckpt.name == "step_000000240"
    assert {p.name for p in ckpt.iterdir()} == {"learner.safetensors", "rng.safetensors", "state.json"}
    state = json.loads((ckpt / "state.json").read_text())
    assert state["episode"] == 6 and state["updates"] == 3
    assert set(state["files"]) == {"learner.safetensors", "rng.safetensors"}
    tensors, meta = load_tensors(ckpt / "learner.safetensors")
    assert meta["learner"]["kind"] == "ppo" and any(k.startswith("opt/") for k in tensors)
    assert any((out / "tensorboard").iterdir())
    from policies.steering_head import SteeringHead

    head = SteeringHead.from_pretrained(out / "steering_head")
    assert torch.equal(head.state_dict()["actor.net.0.weight"], tensors["model/policy.mean.0.weight"])
    assert "libero_90/58" in (out / "steering_head" / "README.md").read_text()


@pytest.mark.slow
@pytest.mark.libero
@pytest.mark.render
def test_a_killed_dsrl_ppo_run_resumes_to_the_same_result(finished_run, tmp_path):
    reference, _ = finished_run
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-c", CLI, *_train_args(out)], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    pointer = out / "checkpoints" / "latest.json"
    deadline = time.time() + 400
    while time.time() < deadline and proc.poll() is None:
        if pointer.is_file() and json.loads(pointer.read_text())["checkpoint"] >= "step_000000080":
            break
        time.sleep(0.1)
    time.sleep(1.0)  # into the next rollout, so the kill loses work past the checkpoint
    assert proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (out / "summary.json").exists()
    resumed = _run_cli(["train", "--resume", str(out), *_train_args(out)[1:-2]])
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    ours, theirs = (json.loads((d / "summary.json").read_text()) for d in (out, reference))
    assert ours == theirs
    assert _records(out) == _records(reference)  # every update's losses and every episode, in order, once
    final = lambda d: load_tensors(d / "checkpoints" / "step_000000240" / "learner.safetensors")[0]  # noqa: E731
    a, b = final(out), final(reference)
    assert a.keys() == b.keys()
    for key in a:  # networks and Adam moments, bit for bit
        assert torch.equal(a[key], b[key]), key


def test_the_exported_steering_head_acts_as_the_ppo_learner():
    spec = ObservationSpec((16, 16, 3), None, 8)
    cfg = PPOConfig(
        queries_per_rollout=4,
        minibatches=2,
        hidden=(32, 32),
        init_log_std=-0.7,
        encoder=EncoderConfig(cnn_channels=(8, 8), tactile_hidden=(32,)),
    )
    torch.manual_seed(0)
    learner = PPOLearner(spec, 6, cfg)
    with torch.no_grad():
        learner.policy.log_std.copy_(torch.tensor([-0.7, 0.3, -4.0, 1.5, 0.0, -2.2]))
    from policies.steering_head import HeadInfo

    head = steering_head(learner, NoiseSpace(kind="tiled", chunk_len=4, noise_dim=6), HeadInfo())
    obs = spec.observation(
        {"image": torch.randint(0, 255, (3, 16, 16, 3), dtype=torch.uint8).numpy(), "state": torch.randn(3, 8).numpy()},
        "cpu",
    )
    w_head, _ = head(obs, deterministic=True)
    assert torch.allclose(w_head, learner.act(obs, deterministic=True), atol=1e-6)
    _, log_std = head.actor.net(_features(head, obs)).chunk(2, -1)
    bounded = -5.0 + 0.5 * 7.0 * (torch.tanh(log_std) + 1)
    assert torch.allclose(bounded, learner.policy.log_std.detach().expand_as(bounded), atol=1e-4)


def _features(head, obs):
    from tacex_dsrl.networks import concat_features

    return concat_features(head.encoder(obs))


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--variant", "dsrl-ppo", "--weights", "1,1,0"], "--variant dsrl-ppo takes no --weights"),
        (["--variant", "dsrl-ppo", "--utd", "4"], "takes no --batch-size, --utd or --warmup"),
        (["--variant", "dsrl-sac", "--rollout-queries", "8"], "--rollout-queries is an option of dsrl-ppo and dppo"),
        (["--variant", "dsrl-ppo", "--rollout-queries", "2"], "minibatches=4 exceeds queries_per_rollout=2"),
        (["--variant", "dsrl-ppo", "--explore-steps", "10"], "takes no --explore-steps"),
    ],
)
def test_bad_dsrl_ppo_input_is_one_sentence_and_exit_2(tmp_path, capsys, extra, message):
    out = tmp_path / "run"
    status = main(["train", "--task", "58", *extra, "--out", str(out), "--steps", "40", "--device", "cpu"])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and message in err[0], err
    assert not out.exists()


def test_dsrl_ppo_refuses_a_policy_without_a_denoising_chain(tmp_path, capsys):
    out = tmp_path / "run"
    act = pf.build_tiny_act(tmp_path / "act")  # ACT regresses its chunk: no noise to steer
    status = main(
        [
            "train",
            "--task",
            "58",
            "--variant",
            "dsrl-ppo",
            "--policy",
            str(act),
            "--out",
            str(out),
            "--steps",
            "40",
            "--device",
            "cpu",
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and "does not sample from noise" in err[0], err
    assert not out.exists()


# -- dppo ------------------------------------------------------------------------------------------
def _dppo_args(out: Path, steps: int = 160):
    # as _train_args: 60-step episodes, 4-query rollouts; the VLA's action_out_proj is what trains
    return [
        "train",
        "--task",
        "58",
        "--variant",
        "dppo",
        "--policy",
        str(pf.checkpoint("pi0")),
        "--steps",
        str(steps),
        "--eval-every",
        "80",
        "--eval-episodes",
        "1",
        "--checkpoint-every",
        "80",
        "--max-episode-steps",
        "60",
        "--rollout-queries",
        "4",
        "--seed",
        "5",
        "--no-progress",
        "--device",
        "cpu",
        "--out",
        str(out),
    ]


@pytest.fixture(scope="module")
def finished_dppo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("dppo-uninterrupted") / "run"
    done = _run_cli(_dppo_args(out), timeout=1500)  # 600 s ran out on a loaded 2-core machine
    assert done.returncode == 0, done.stderr[-3000:]
    return out, done


@pytest.mark.slow
@pytest.mark.libero
@pytest.mark.render
def test_a_short_dppo_run_saves_the_fine_tuned_vla_as_a_lerobot_policy(finished_dppo_run):
    out, done = finished_dppo_run
    figures = json.loads(done.stdout.strip().splitlines()[0])
    assert figures["env_steps"] == 160 and figures["gradient_steps"] == 2
    config = json.loads((out / "config.json").read_text())
    assert config["variant"]["algorithm"] == "dppo" and config["learner"]["dppo"]["scope"] == "action_out_proj"
    assert config["learner"]["queries_per_rollout"] == 4
    records = _records(out)
    assert [e["env_step"] for e in records if e["kind"] == "eval"] == [0, 80, 160]
    assert len([r for r in records if r["kind"] == "base"]) == 1
    assert [r["env_step"] for r in records if r["kind"] == "update"] == [80, 160]
    ckpt = out / "checkpoints" / "step_000000160"
    tensors, meta = load_tensors(ckpt / "learner.safetensors")
    trained = sorted(k[len("trainable/") :] for k in tensors if k.startswith("trainable/"))
    assert trained and all(k.startswith("action_out_proj.") for k in trained)
    assert meta["learner"]["kind"] == "dppo" and meta["learner"]["num_updates"] == 2
    assert not (out / "steering_head").exists()
    from safetensors.torch import load_file

    saved = load_file(out / "policy" / "model.safetensors")  # LeRobot's policy file: the fine-tuned tensors
    original = load_file(pf.checkpoint("pi0") / "model.safetensors")
    for name in trained:
        key = next(k for k in saved if k.endswith(name))
        assert torch.equal(saved[key], tensors[f"trainable/{name}"]) and not torch.equal(saved[key], original[key])
    assert json.loads((out / "policy" / "config.json").read_text())["num_inference_steps"] == 10
    summary = json.loads((out / "summary.json").read_text())
    assert 0 <= summary["final_return"] <= 1 and summary["base_success_rate"] is not None


@pytest.mark.slow
@pytest.mark.libero
@pytest.mark.render
def test_tacex_dsrl_eval_loads_and_evaluates_the_fine_tuned_policy_a_dppo_run_wrote(finished_dppo_run, tmp_path):
    out, _ = finished_dppo_run
    policy = out / "policy"
    assert (policy / pf.SIZE_FILE).is_file()  # the shrunk π0's sizes travel with its fine-tuned copy
    # a fresh process without the test's shrunk-π0 context, as a user runs it
    args = ["--task", "58", "--episodes", "2", "--seed", "4", "--max-episode-steps", "40"]
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "cli.main",
            "eval",
            "--policy",
            str(policy),
            *args,
            "--output",
            str(tmp_path / "e.json"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert "libero_90/58" in done.stdout and "success rate" in done.stdout
    summary = json.loads((tmp_path / "e.json").read_text())
    assert summary["episodes"] == 2 and [r["steps"] for r in summary["results"]] == [40, 40]
    assert summary["policy"] == str(policy)
    # what that eval loads is the fine-tuned VLA (LeRobot's own sampler at DPPO's 10 steps), not the base policy
    from policies.runner import load_policy

    loaded = load_policy(policy)
    assert loaded.policy.config.num_inference_steps == 10
    tensors, _ = load_tensors(out / "checkpoints" / "step_000000160" / "learner.safetensors")
    original = pf.load_tiny("pi0").policy.model.state_dict()
    mine = loaded.policy.model.state_dict()
    trained = [k[len("trainable/") :] for k in tensors if k.startswith("trainable/")]
    assert trained and all(torch.equal(mine[k], tensors[f"trainable/{k}"]) for k in trained)
    assert not all(torch.equal(mine[k], original[k]) for k in trained)
    assert all(torch.equal(mine[k], original[k]) for k in mine if k not in trained)


@pytest.mark.slow
@pytest.mark.libero
@pytest.mark.render
def test_a_killed_dppo_run_resumes_to_the_same_result(finished_dppo_run, tmp_path):
    reference, _ = finished_dppo_run
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-c", CLI, *_dppo_args(out)], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    pointer = out / "checkpoints" / "latest.json"
    deadline = time.time() + 400
    while time.time() < deadline and proc.poll() is None and not pointer.is_file():
        time.sleep(0.1)
    time.sleep(1.0)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    resumed = _run_cli(["train", "--resume", str(out), *_dppo_args(out)[1:-2]])
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert _records(out) == _records(reference)
    a, b = (load_tensors(d / "checkpoints" / "step_000000160" / "learner.safetensors")[0] for d in (out, reference))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--variant", "dppo", "--weights", "1,1,0"], "--variant dppo takes no --weights"),
        (["--variant", "dppo", "--dppo-scope", "everything"], "unknown DPPO fine-tune scope 'everything'; accepted: "),
        (["--variant", "dsrl-sac", "--dppo-scope", "all"], "--dppo-scope is a dppo option"),
        (["--variant", "dppo", "--batch-size", "8"], "takes no --batch-size, --utd or --warmup"),
    ],
)
def test_bad_dppo_input_is_one_sentence_and_exit_2(tmp_path, capsys, extra, message):
    out = tmp_path / "run"
    status = main(["train", "--task", "58", *extra, "--out", str(out), "--steps", "40", "--device", "cpu"])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and message in err[0], err
    assert not out.exists()


def test_dppo_refuses_a_policy_without_a_denoising_chain_it_supports(tmp_path, capsys):
    out = tmp_path / "run"
    with pf.shrunk_pi0():
        # π0.5: flow matching, but no DPPO chain
        pi05 = pf.build_tiny_pi05(tmp_path / "pi05", pf.save_tiny_tokenizer(tmp_path / "tok"))
        status = main(
            [
                "train",
                "--task",
                "58",
                "--variant",
                "dppo",
                "--policy",
                str(pi05),
                "--tokenizer",
                str(tmp_path / "tok"),
                "--out",
                str(out),
                "--steps",
                "40",
                "--device",
                "cpu",
            ]
        )
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1 and "has no denoising chain DPPO can fine-tune" in err[0], err
    assert not out.exists()


@pytest.mark.parametrize("variant", ["dsrl-ppo", "dppo"])
def test_resuming_a_ppo_run_with_another_rollout_size_is_refused_and_leaves_it_untouched(variant, tmp_path, capsys):
    from app.train import resolved_config
    from cli.main import build_subcommand_parser
    from cli.train import request_from_args

    out = tmp_path / "run"
    args = [
        "--task",
        "58",
        "--variant",
        variant,
        "--policy",
        "/not/loaded/before/the/checks",
        "--steps",
        "80",
        "--rollout-queries",
        "8",
        "--device",
        "cpu",
    ]
    parsed = build_subcommand_parser("train").parse_args([*args, "--out", str(out)])
    req, learner_cfg, run_cfg = request_from_args(parsed)
    out.mkdir()
    (out / "config.json").write_text(json.dumps(resolved_config(req, learner_cfg, run_cfg)))
    before = (out / "config.json").read_bytes()
    changed = [("16" if a == "8" else a) for a in args]
    assert main(["train", "--resume", str(out), *changed]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "another config" in err[0] and "learner.queries_per_rollout" in err[0], err
    assert (out / "config.json").read_bytes() == before and sorted(p.name for p in out.iterdir()) == ["config.json"]
