"""``tacex-dsrl sweep`` on Ray Tune: the grid and its run directories, a 2-trial local sweep, a re-run that skips
finished trials, and a trial killed after its first checkpoint that Ray restarts and that resumes to the same result."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from app.sweep import SweepRequest, Trial, build, execute, finished, parse_set, plan, sweep
from tacex_dsrl.errors import UserError

ROOT = Path(__file__).resolve().parents[1]
# tiny exploration runs on explore/single (state + tactile, no camera): a few seconds each
TINY = (("steps", (300,)), ("checkpoint_every", (100,)), ("curve_window", (100,)))
LEARNING = (
    ("steps", (600,)),
    ("checkpoint_every", (150,)),
    ("curve_window", (150,)),
    ("learner.sac.hidden", ([16, 16],)),
    ("learner.dynamics.hidden", ([16],)),
    ("learner.dynamics.num_members", (3,)),
    ("learner.train.batch_size", (16,)),
    ("learner.train.warmup_steps", (60,)),
)


@pytest.fixture(autouse=True)
def ray_tmp(monkeypatch):
    """Ray's session files in a short temporary directory: its socket paths must stay under 107 characters, which
    pytest's own temporary directories (``/tmp/pytest-of-<user>/pytest-<n>/popen-gw<k>/...`` under xdist) overrun."""
    with tempfile.TemporaryDirectory(prefix="ray", ignore_cleanup_errors=True) as short:
        monkeypatch.setenv("RAY_TMPDIR", short)
        monkeypatch.setenv("MUJOCO_GL", os.environ.get("MUJOCO_GL", "egl"))
        yield


def _cli_args(*argv: str) -> argparse.Namespace:
    import cli.sweep

    parser = argparse.ArgumentParser()
    cli.sweep.add_arguments(parser)
    return parser.parse_args(list(argv))


def test_set_values_split_on_top_level_commas_and_read_as_json():
    assert parse_set("learner.train.utd=2,4") == ("learner.train.utd", (2, 4))
    assert parse_set("learner.sac.hidden=[64,64],[32, 32]") == ("learner.sac.hidden", ([64, 64], [32, 32]))
    assert parse_set('request.policy="a,b",dir') == ("request.policy", ("a,b", "dir"))
    for bad in ("utd", "=2", "utd=", "utd=2,,4"):
        with pytest.raises(UserError, match="--set"):
            parse_set(bad)


def test_the_grid_is_every_combination_with_one_run_directory_named_from_its_config(tmp_path):
    from cli.sweep import request_from_args

    req = request_from_args(
        _cli_args(
            "train",
            "--tasks",
            "58,69",
            "--variants",
            "dsrl-tacex",
            "--weights",
            "1,1,0;0,1,0",
            "--seeds",
            "0,1",
            "--set",
            "learner.train.utd=2,4",
            "--set",
            "run.total_env_steps=80",
            "--out",
            str(tmp_path),
        )
    )
    trials = plan(req)
    assert len(trials) == 2 * 2 * 2 * 2
    names = {t.name for t in trials}
    assert "learner.train.utd=4/libero_90-58/dsrl-tacex-010/seed1" in names and len(names) == 16
    t = next(t for t in trials if t.name == "learner.train.utd=4/libero_90-69/dsrl-tacex-110/seed0")
    assert Path(t.out) == tmp_path.resolve() / t.name
    request, learner, run = build(t)
    assert learner.train.utd == 4 and run.total_env_steps == 80 and run.seed == 0 and run.device == "auto"
    assert str(request.weights) == "1,1,0" and request.task == "69" and request.out == t.out
    assert run.checkpoint_every == run.eval_every  # as `tacex-dsrl train`


def test_an_explore_grid_uses_the_exploration_layout_and_its_configs(tmp_path):
    from tacex_dsrl.explore_experiment import run_dir

    req = SweepRequest(
        kind="explore",
        tasks=("single",),
        variants=("0,1,0", "random"),
        seeds=(3,),
        preset="short",
        sets=(("steps", (300, 600)), ("learner.train.utd", (2,))),
        out=tmp_path,
    )
    trials = plan(req)
    assert [Path(t.out) for t in trials] == [
        run_dir(tmp_path.resolve() / f"steps={n}", "single", v, 3) for n in (300, 600) for v in ("0,1,0", "random")
    ]
    cfg = build(trials[-1])
    assert cfg.steps == 600 and cfg.learner.train.utd == 2 and cfg.variants == ("random",) and cfg.seeds == (3,)


@pytest.mark.parametrize(
    "kind, sets, message",
    [
        ("train", (("learner.train.utdd", (2,)),), "TrainConfig has no field 'utdd'; accepted: .*utd"),
        ("train", (("utd", (2,)),), "start with request., learner. or run."),
        ("train", (("run.seed", (1,)),), "cannot change seed"),
        ("train", (("learner.train.utd", (0,)),), "utd"),
        ("explore", (("seeds", ([1],)),), "cannot change seeds"),
        ("explore", (("steps", (-1,)),), "steps must be positive"),
    ],
)
def test_a_bad_set_is_one_sentence_before_anything_runs(tmp_path, kind, sets, message):
    variants = ("dsrl-sac",) if kind == "train" else ("random",)
    tasks = ("58",) if kind == "train" else ("single",)
    with pytest.raises(UserError, match=message):
        sweep(SweepRequest(kind=kind, tasks=tasks, variants=variants, sets=sets, preset="short", out=tmp_path / "s"))
    assert not (tmp_path / "s").exists()


def test_an_unknown_variant_or_task_is_one_sentence(tmp_path):
    with pytest.raises(UserError, match="unknown variant 'dsrl-foo'"):
        plan(SweepRequest(tasks=("58",), variants=("dsrl-foo",), out=tmp_path))
    with pytest.raises(UserError, match="takes no --weights"):
        plan(SweepRequest(tasks=("58",), variants=("dsrl-sac",), weights=("1,1,0",), out=tmp_path))
    with pytest.raises(UserError, match="999"):
        plan(SweepRequest(tasks=("999",), variants=("dsrl-sac",), out=tmp_path))
    with pytest.raises(UserError, match="scene"):
        plan(SweepRequest(kind="explore", tasks=("nowhere",), variants=("random",), preset="short", out=tmp_path))


def test_ppo_variants_are_trials_whose_learner_keys_are_their_own_settings(tmp_path):
    from app.ppo import DPPOSettings
    from tacex_dsrl.config import LearnerConfig
    from tacex_dsrl.ppo import PPOConfig

    trials = plan(
        SweepRequest(
            tasks=("58",),
            variants=("dsrl-sac", "dsrl-ppo", "dppo"),
            seeds=(1,),
            sets=(("run.total_env_steps", (400,)),),
            out=tmp_path,
        )
    )
    assert [t.name for t in trials] == [f"libero_90-58/{v}/seed1" for v in ("dsrl-sac", "dsrl-ppo", "dppo")]
    built = {t.variant: build(t) for t in trials}
    assert type(built["dsrl-sac"][1]) is LearnerConfig
    assert built["dsrl-ppo"][1] == PPOConfig() and built["dppo"][1] == DPPOSettings()
    assert all(b[2].total_env_steps == 400 and b[2].seed == 1 for b in built.values())
    # learner.* keys are the paths of each variant's config.json "learner" section
    (ppo,) = plan(
        SweepRequest(variants=("dsrl-ppo",), sets=(("learner.queries_per_rollout", (64, 128)),), out=tmp_path / "p")
    )[:1]
    assert build(ppo)[1].queries_per_rollout == 64 and "learner.queries_per_rollout=64" in ppo.name
    (dppo,) = plan(
        SweepRequest(
            variants=("dppo",),
            sets=(("learner.dppo.scope", ("action_projections",)), ("learner.dppo.clip", (0.05,))),
            out=tmp_path / "d",
        )
    )
    settings = build(dppo)[1]
    assert (settings.dppo.scope, settings.dppo.clip, settings.queries_per_rollout) == ("action_projections", 0.05, 512)


@pytest.mark.parametrize(
    "variant, sets, weights, message",
    [
        ("dsrl-ppo", (("learner.train.utd", (2,)),), None, "PPOConfig has no field 'train'"),
        ("dppo", (("learner.dppo.scope", ("decoder_only",)),), None, "unknown DPPO fine-tune scope 'decoder_only'"),
        ("dppo", (("learner.queries_per_rollout", (2,)),), None, "minibatches=4 exceeds queries_per_rollout=2"),
        ("dsrl-ppo", (), "1,1,0", "--variant dsrl-ppo takes no --weights"),
        ("dppo", (), "0,1,0", "--variant dppo takes no --weights"),
    ],
)
def test_bad_ppo_trials_are_one_sentence_before_anything_runs(tmp_path, variant, sets, weights, message):
    with pytest.raises(UserError, match=message) as err:
        sweep(SweepRequest(variants=(variant,), sets=sets, weights=(weights,), out=tmp_path / "s"))
    assert "\n" not in str(err.value)
    assert not (tmp_path / "s").exists()


def _explore_json(trial: Trial) -> dict:
    data = json.loads((Path(trial.out) / "explore.json").read_text())
    data.pop("seconds")  # wall time
    return data


def test_a_two_trial_local_sweep_writes_runs_table_and_plots_and_a_rerun_skips_them(tmp_path):
    req = SweepRequest(
        kind="explore",
        tasks=("single",),
        variants=("random",),
        seeds=(0, 1),
        preset="short",
        sets=TINY,
        out=tmp_path / "sweep",
        num_cpus=2,
    )
    lines = []
    rows = sweep(req, log=lines.append)
    assert [(r["trial"], r["status"], r["attempts"]) for r in rows] == [
        ("single/random/seed0", "finished", 1),
        ("single/random/seed1", "finished", 1),
    ]
    for row, trial in zip(rows, plan(req)):
        result = json.loads((Path(trial.out) / "explore.json").read_text())
        assert result["steps"] == 300 and result["seed"] == trial.seed
        assert row["pad_contact_frequency"] == result["pad_contact_frequency"]
    csv_text = (tmp_path / "sweep" / "results.csv").read_text().splitlines()
    assert csv_text[0].startswith("trial,status,attempts,task,variant,weights,seed,steps") and len(csv_text) == 3
    assert "| single/random/seed1 | finished | 1 |" in (tmp_path / "sweep" / "results.md").read_text()
    assert (tmp_path / "sweep" / "plots" / "single_pad_contact.png").is_file()
    assert (tmp_path / "sweep" / "plots" / "explore_table.csv").is_file()
    assert "2 trials, 0 finished, 2 to run" in lines[0]

    stamps = [(Path(t.out) / "explore.json").stat().st_mtime_ns for t in plan(req)]
    lines.clear()
    again = sweep(req, log=lines.append)
    assert "2 trials, 2 finished, 0 to run" in lines[0]
    assert [r["attempts"] for r in again] == [1, 1]  # no trial started again
    assert [(Path(t.out) / "explore.json").stat().st_mtime_ns for t in plan(req)] == stamps


def test_a_trial_reports_progress_and_its_result(tmp_path):
    (trial,) = plan(
        SweepRequest(kind="explore", tasks=("single",), variants=("random",), preset="short", sets=TINY, out=tmp_path)
    )
    reports = []
    result = execute(trial, reports.append, poll_s=0.05)
    assert reports[-1] is result and result["done"] and result["attempt"] == 1
    assert (
        result["env_step"] == 300
        and result["env_steps_per_s"] > 0
        and result["pad_contact_frequency"] == _explore_json(trial)["pad_contact_frequency"]
    )
    assert all(not r["done"] for r in reports[:-1])


SWEEP_CLI = (
    "import sys; from cli.main import main; import argparse, cli.sweep as s; p = argparse.ArgumentParser(); "
    "s.add_arguments(p); sys.exit(s.run(p.parse_args(sys.argv[1:])))"
)


@pytest.mark.slow
def test_a_trial_killed_after_its_first_checkpoint_is_restarted_and_resumes_to_the_uninterrupted_result(tmp_path):
    from app.explore import run_one

    out = tmp_path / "sweep"
    sets = [f"--set={k}={json.dumps(v[0], separators=(',', ':'))}" for k, v in LEARNING]
    argv = [
        "explore",
        "--tasks",
        "single",
        "--variants",
        "0,1,0",
        "--seeds",
        "0",
        "--preset",
        "short",
        *sets,
        "--out",
        str(out),
        "--num-cpus",
        "2",
        "--max-failures",
        "2",
        "--no-plots",
    ]
    proc = subprocess.Popen(
        [sys.executable, "-c", SWEEP_CLI, *argv],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    (trial,) = plan(
        SweepRequest(kind="explore", tasks=("single",), variants=("0,1,0",), preset="short", sets=LEARNING, out=out)
    )
    attempts, checkpoint = Path(trial.record), Path(trial.out) / "checkpoint" / "state.json"
    deadline, killed = time.time() + 240, None
    while time.time() < deadline and proc.poll() is None:
        if attempts.is_file() and checkpoint.is_file():
            killed = json.loads(attempts.read_text())["attempts"][0]["pid"]
            os.kill(killed, signal.SIGKILL)  # the Ray worker running the trial, mid-run
            break
        time.sleep(0.05)
    assert killed is not None, "the trial ended (or never checkpointed) before it could be killed"
    assert not (Path(trial.out) / "explore.json").exists()
    stdout, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, stdout[-3000:]
    record = json.loads(attempts.read_text())["attempts"]
    assert len(record) == 2 and record[1]["pid"] != killed
    assert "| single/010/seed0 | finished | 2 |" in (out / "results.md").read_text()

    import torch

    twin, threads = tmp_path / "twin", torch.get_num_threads()
    torch.set_num_threads(trial.threads)  # as the trial ran: CPU kernels give other bits with other thread counts
    try:
        run_one("single", "0,1,0", 0, build(trial), twin)  # the same run, never interrupted
    finally:
        torch.set_num_threads(threads)
    ours, theirs = _explore_json(trial), json.loads((twin / "explore.json").read_text())
    theirs.pop("seconds")
    assert ours["grad_steps"] > 0 and ours == theirs


@pytest.mark.slow
@pytest.mark.libero
@pytest.mark.render
def test_a_train_trial_runs_app_train_and_reports_success_and_bonus(tmp_path):
    from policies import tiny as pf

    sets = {
        "request.policy": str(pf.checkpoint("pi0")),
        "request.max_episode_steps": 20,
        "run.total_env_steps": 40,
        "run.eval_every": 40,
        "run.eval_episodes": 1,
        "run.checkpoint_every": 20,
        "run.device": "cpu",
        "learner.train.batch_size": 8,
        "learner.train.utd": 1,
        "learner.train.warmup_steps": 10,
    }
    (trial,) = plan(
        SweepRequest(
            tasks=("58",),
            variants=("dsrl-tacex",),
            weights=("1,1,0",),
            seeds=(3,),
            sets=tuple((k, (v,)) for k, v in sets.items()),
            out=tmp_path,
        )
    )
    out = Path(trial.out)
    out.mkdir(parents=True)
    (out / "config.json").write_text("{}")  # as a trial killed before its first checkpoint leaves its directory
    reports = []
    with pf.shrunk_pi0():
        result = execute(trial, reports.append, poll_s=2.0)
    summary = json.loads((out / "summary.json").read_text())
    assert result["final_return"] == summary["final_return"] and result["env_step"] == 40 == summary["env_steps"]
    assert result["success_rate"] == summary["final_success_rate"] and "bonus_gain" in result
    assert json.loads((out / "config.json").read_text())["learner"]["train"]["utd"] == 1


@pytest.mark.slow
@pytest.mark.libero
@pytest.mark.render
@pytest.mark.parametrize("variant", ["dsrl-ppo", "dppo"])
def test_a_ppo_train_trial_runs_app_train_reports_its_summary_and_is_then_skipped(tmp_path, variant):
    from policies import tiny as pf

    sets = {
        "request.policy": str(pf.checkpoint("pi0")),
        "request.max_episode_steps": 40,
        "run.total_env_steps": 80,
        "run.eval_every": 40,
        "run.eval_episodes": 1,
        "run.device": "cpu",
        "learner.queries_per_rollout": 4,
    }
    (trial,) = plan(
        SweepRequest(
            tasks=("58",), variants=(variant,), seeds=(2,), sets=tuple((k, (v,)) for k, v in sets.items()), out=tmp_path
        )
    )
    reports = []
    with pf.shrunk_pi0():
        result = execute(trial, reports.append, poll_s=2.0)
    out = Path(trial.out)
    summary = json.loads((out / "summary.json").read_text())
    assert result["done"] and result["env_step"] == 80 == summary["env_steps"]
    assert result["final_success_rate"] == summary["final_success_rate"] and result["gradient_steps"] == 1
    config = json.loads((out / "config.json").read_text())
    assert config["request"]["variant"] == variant and config["learner"]["queries_per_rollout"] == 4
    assert (out / ("policy" if variant == "dppo" else "steering_head") / "model.safetensors").is_file()
    assert finished(trial)  # a re-run of the sweep skips it
