"""``app.explore`` and the typed exploration variants: selections, runs on the real scene, resume and overwrite."""

from __future__ import annotations

import json

import numpy as np
import pytest

import tasks
from app.explore import Selection, explore, offline, scene_env
from tacex_dsrl import explore_experiment as ex
from tacex_dsrl.errors import UserError
from tacex_dsrl.learner import DrQLearner, MaxInfoSACLearner
from tacex_dsrl.replay import ReplayBuffer
from tacex_dsrl.types import ObservationSpec
from tacex_dsrl.weights import ModalityWeights
from tasks.safety import REFERENCE_FORCE, ForceCap


def test_variants_are_typed_values_that_say_what_they_run():
    spec = ObservationSpec((16, 16, 3), (4, 8, 3), 8)
    curious, random, drq = ex.as_variant("1,1,0"), ex.as_variant("random"), ex.as_variant("drq")
    assert curious == ex.Curious(ModalityWeights(1, 1, 0)) and curious.name == "1,1,0"
    assert (curious.images, ex.as_variant("0,1,0").images, random.images, drq.images) == (True, False, False, True)
    assert (curious.reward, random.reward, drq.reward) == ("none", "none", "task")
    assert (curious.offline, random.offline, drq.offline) == (True, True, False)
    learner = curious.make_learner(spec, 4, ex.cpu_learner_config())
    assert type(learner) is MaxInfoSACLearner and learner.weights == ModalityWeights(1, 1, 0)
    assert random.make_learner(spec, 4, ex.cpu_learner_config()) is None
    trained = drq.make_learner(
        spec, 4, ex.cpu_learner_config()
    )  # the cpu preset's encoder is frozen; DrQ trains its own
    assert type(trained) is DrQLearner and not trained.cfg.encoder.frozen
    assert ex.PRESETS["short"].explorers == (ex.as_variant("0,1,0"), ex.RandomActions())
    assert ex.VARIANT_NAMES[-2:] == ("random", "drq") and len(ex.VARIANTS) == len(ex.VARIANT_NAMES)


def test_variant_names_are_checked_and_normalized():
    assert ex.check_variants(["0,1.0,0", "drq", ex.DrQ()]) == ("0,1,0", "drq", "drq")
    with pytest.raises(UserError, match=r"unknown variant\(s\) \['2,0,0', 'curious'\]; accepted: 0,1,0, "):
        ex.check_variants(["2,0,0", "curious"])
    with pytest.raises(UserError, match="needs non-zero ModalityWeights"):
        ex.Curious(ModalityWeights())


@pytest.mark.parametrize(
    "change, message",
    [
        ({"variants": ("curious",)}, r"unknown variant\(s\) \['curious'\]"),
        ({"tail_fraction": 0.0}, r"tail_fraction must be in \(0, 1\]"),
        ({"seeds": ()}, "seeds must be a non-empty tuple"),
        ({"scenes": ()}, "scenes must be a non-empty tuple"),
        ({"steps": 0}, "steps must be positive, got 0"),
    ],
)
def test_the_experiment_config_checks_itself(change, message):
    with pytest.raises(UserError, match=message):
        ex.ExperimentConfig(**change)


def test_a_selection_takes_its_scenes_from_tasks():
    with pytest.raises(UserError, match=r"unknown scene\(s\) \['triple'\]; accepted: single, multi"):
        Selection(scenes=("triple",)).config()
    assert Selection(preset="cpu", scenes=tasks.EXPLORE_SCENES[:1]).config().scenes == ("single",)
    assert tasks.check_scenes(["multi"]) == ("multi",)
    with pytest.raises(UserError, match="unknown preset 'huge'; accepted: short, cpu, paper"):
        Selection(preset="huge")


def test_explore_runs_on_the_scene_env_then_resume_skips_and_a_second_start_is_refused(tmp_path):
    chosen = Selection(preset="short", variants=("random",), seeds=(0,), steps=60, out=tmp_path)
    lines: list[str] = []
    summary, plots = explore(chosen, report=lines.append)
    out = ex.run_dir(tmp_path, "single", "random", 0)
    saved = json.loads((out / "explore.json").read_text())
    assert saved["steps"] == 60 and saved["variant"] == "random" and saved["images"] is False
    assert saved["safety"]["enforced"] is False and saved["safety"]["steps"] == 60  # measured without a cap
    env = tasks.make_env("explore/single", images=False)
    assert saved["objects"] == list(env.object_names)
    env.close()
    assert len(lines) == 1 and lines[0].startswith("single random seed 0: pad contact")
    assert summary["scenes"]["single"]["variants"]["random"]["n_seeds"] == 1 and plots
    before = (out / "explore.json").read_bytes()
    with pytest.raises(UserError, match="already holds a run; pass --resume"):
        explore(chosen, report=lines.append)
    explore(chosen, resume=True, report=lines.append)  # finished: skipped, not run again
    assert (out / "explore.json").read_bytes() == before
    # the offline phase reads the kept buffer and evaluates on the scene's env
    result, _ = offline(
        Selection(preset="short", variants=("random",), seeds=(0,), steps=60, offline_updates=4, out=tmp_path),
        report=lines.append,
    )
    done = json.loads((out / "offline.json").read_text())
    assert (
        done["updates"] == 4
        and len(done["eval_returns"]) == 1
        and lines[-1].startswith("single random seed 0: offline")
    )


def test_offline_without_a_buffer_is_refused_before_any_env_is_built(tmp_path, monkeypatch):
    def no_env(*args, **kwargs):
        raise AssertionError("an env was built")

    monkeypatch.setattr(tasks, "make_env", no_env)
    with pytest.raises(UserError, match="run `tacex-dsrl explore` for it first"):
        offline(Selection(preset="short", seeds=(0,), out=tmp_path))


def test_an_uncapped_run_records_its_force_figures_and_measuring_them_changes_no_transition(tmp_path):
    # random actions seldom touch the cube in 90 steps; a noisy sensor gives the measuring wrapper forces to read
    chosen = Selection(
        preset="short",
        variants=("random",),
        seeds=(0,),
        steps=90,
        offline_updates=0,
        out=tmp_path / "a",
        tactile_noise="gaussian=0.2",
    )
    summary, _ = explore(chosen, report=lambda line: None)
    out = ex.run_dir(tmp_path / "a", "single", "random", 0)
    saved = json.loads((out / "explore.json").read_text())
    safety = saved["safety"]
    assert saved["max_contact_force"] is None and safety["enforced"] is False and safety["max_force"] == REFERENCE_FORCE
    assert safety["steps"] == 90 and safety["episodes"] == 3 == len(safety["peak_force"])  # 30-step episodes
    assert safety["interventions"] == 0 and safety["intervention_rate"] == 0.0
    # the same run on the env without the measuring wrapper (only the noise) stores the same transitions, bit for bit
    cfg = chosen.config()
    env, cap = scene_env(cfg, "single", 0, False, chosen.sensor())
    assert cap is None and not isinstance(env, ForceCap)
    try:
        ex.explore_run(env, "single", "random", 0, cfg, tmp_path / "bare")
    finally:
        env.close()
    measured = ReplayBuffer.load(out / "buffer.safetensors").fields
    bare = ReplayBuffer.load(tmp_path / "bare" / "buffer.safetensors").fields
    assert measured.keys() == bare.keys()
    for key in bare:
        np.testing.assert_array_equal(measured[key], bare[key], err_msg=key)
    # its figures are the buffer's: each episode's peak summed normal force (reset reading included)
    normal = bare["next_obs/tactile"][:90, ..., 0].astype(np.float64).sum(axis=(1, 2))
    first = bare["obs/tactile"][[0, 30, 60], ..., 0].astype(np.float64).sum(axis=(1, 2))
    peaks = np.maximum(np.maximum(normal.reshape(3, 30).max(axis=1), first), 0.0)
    np.testing.assert_allclose(safety["peak_force"], peaks, atol=0.02)  # the buffer holds float16
    taxel = np.sqrt((bare["next_obs/tactile"][:90].astype(np.float64) ** 2).sum(-1)).max(axis=(1, 2))
    over = lambda margin: int(((normal > REFERENCE_FORCE + margin) | (taxel > REFERENCE_FORCE + margin)).sum())
    assert 0 < over(0.05) <= safety["violations"] <= over(-0.05)  # steps over 10 N, summed or at a taxel
    assert saved["tactile_noise"] == "gaussian=0.2" and safety["peak_force_max"] > REFERENCE_FORCE
    # and the summary row aggregates them (one seed: s.e. 0)
    row = summary["scenes"]["single"]["variants"]["random"]["safety"]
    assert tuple(row["peak_force_mean"]) == (pytest.approx(safety["peak_force_mean"]), 0.0)
    assert row["violation_rate"][0] == pytest.approx(safety["violations"] / 90) and row["enforced"] is False
    assert row["n_seeds"] == 1 and row["max_force"] == REFERENCE_FORCE
    table = (tmp_path / "a" / "single_table.md").read_text()
    assert f"{safety['peak_force_mean']:.2f} ± 0.00" in table and "at 10 N" in table


@pytest.mark.slow
def test_an_uncapped_n_env_run_merges_the_measured_force_figures_of_all_envs(tmp_path):
    chosen = Selection(preset="short", variants=("random",), seeds=(1,), steps=70, out=tmp_path, num_envs=2)
    explore(chosen, report=lambda line: None)
    saved = json.loads((ex.run_dir(tmp_path, "single", "random", 1) / "explore.json").read_text())
    safety = saved["safety"]
    # two envs: a round of two 30-step episodes, then the last 10 steps as two 5-step ones
    assert safety["steps"] == 70 and safety["episodes"] == 4 == len(safety["peak_force"])
    assert safety["enforced"] is False and safety["max_force"] == REFERENCE_FORCE and safety["interventions"] == 0
    assert saved["max_contact_force"] is None and saved["num_envs"] == 2
