"""tacex-dsrl explore / offline refuse bad input with one sentence and exit status 2."""

import pytest

from cli.main import main


@pytest.mark.parametrize(
    "argv, message",
    [
        (["explore", "--preset", "huge"], "unknown preset 'huge'; accepted: short, cpu"),
        (["explore", "--variants", "0,1,0;curious"], "unknown variant(s) ['curious']"),
        (["explore", "--scenes", "triple"], "unknown scene(s) ['triple']; accepted: single, multi"),
        (["explore", "--seeds", "a,b"], "--seeds 'a,b' is not a comma list of integers"),
        (["offline", "--steps", "0"], "steps must be positive, got 0"),
        (["explore", "--variants", "0,-1,0"], "unknown variant(s) ['0,-1,0']"),
        (["offline", "--offline-learner", "cql"], "unknown offline learner 'cql'; accepted: iql, sac"),
    ],
)
def test_bad_options_exit_2_with_one_sentence(argv, message, capsys, tmp_path):
    assert main([*argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_offline_without_exploration_runs_names_the_missing_buffer(capsys, tmp_path):
    assert main(["offline", "--out", str(tmp_path / "none")]) == 2
    assert "run `tacex-dsrl explore` for it first" in capsys.readouterr().err


def test_explore_refuses_to_overwrite_an_existing_run(capsys, tmp_path):
    from tacex_dsrl.explore_experiment import run_dir

    out = run_dir(tmp_path, "single", "0,1,0", 1)
    out.mkdir(parents=True)
    (out / "explore.json").write_text("{}")
    # seed 0 has no run yet, seed 1 has one: refused before seed 0 starts
    assert main(["explore", "--out", str(tmp_path), "--variants", "0,1,0", "--seeds", "0,1"]) == 2
    assert "pass --resume to continue it or --overwrite" in capsys.readouterr().err
    assert (out / "explore.json").read_text() == "{}", "nothing saved was lost"
    assert not run_dir(tmp_path, "single", "0,1,0", 0).exists(), "no run started before the check"


def test_summary_only_runs_nothing_and_writes_the_table_of_what_exists(capsys, tmp_path):
    assert main(["explore", "--preset", "cpu", "--out", str(tmp_path), "--summary-only"]) == 0
    assert not (tmp_path / "single").exists(), "no run was started"
    assert (tmp_path / "single_table.md").exists() and (tmp_path / "multi_summary.json").exists()


def test_bonus_and_aggregation_options_reach_the_learner_config():
    import argparse

    from cli.experiment_args import add_selection_arguments, selection

    parser = argparse.ArgumentParser()
    add_selection_arguments(parser)
    cfg = selection(parser.parse_args(["--preset", "cpu", "--bonus", "maxinfo", "--aggregation", "norm"])).config()
    assert (cfg.learner.dynamics.bonus, cfg.learner.dynamics.aggregation) == ("maxinfo", "norm")
    cfg = selection(parser.parse_args(["--preset", "cpu"])).config()
    assert (cfg.learner.dynamics.bonus, cfg.learner.dynamics.aggregation) == ("intrinsic", "log_ratio")


def test_the_options_become_one_typed_selection():
    import argparse
    from pathlib import Path

    from cli.experiment_args import add_selection_arguments, selection

    parser = argparse.ArgumentParser()
    add_selection_arguments(parser)
    chosen = selection(
        parser.parse_args(
            [
                "--preset",
                "cpu",
                "--scenes",
                "multi",
                "--variants",
                "1,1,0; random",
                "--seeds",
                "3,4",
                "--steps",
                "500",
                "--threads",
                "2",
            ]
        )
    )
    assert (chosen.scenes, chosen.variants, chosen.seeds, chosen.steps, chosen.threads) == (
        ("multi",),
        ("1,1,0", "random"),
        (3, 4),
        500,
        2,
    )
    cfg = chosen.config()
    assert (cfg.scenes, cfg.variants, cfg.seeds, cfg.steps) == (("multi",), ("1,1,0", "random"), (3, 4), 500)
    assert cfg.offline_updates == 20_000 and cfg.offline_learner == "iql"  # the preset's
    assert chosen.root == Path("runs/explore-cpu")
    paper = selection(parser.parse_args(["--preset", "paper", "--offline-learner", "iql", "--offline-updates", "9"]))
    assert (paper.config().offline_learner, paper.config().offline_updates) == ("iql", 9)
    from tacex_dsrl.explore_experiment import PRESETS

    assert PRESETS["paper"].offline_learner == "sac", "the paper's offline learner"


def test_scene_option_help_names_the_scenes_tasks_offers(capsys):
    import tasks
    from cli.main import build_subcommand_parser

    build_subcommand_parser("explore").print_help()
    out = " ".join(capsys.readouterr().out.split())
    assert f"comma list of scenes: {', '.join(tasks.EXPLORE_SCENES)}" in out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["explore", "--tactile-noise", "gaussian=-1"], "tactile noise gaussian=-1.0 must be a finite number >= 0"),
        (["explore", "--tactile-noise", "blur=2"], "blur"),
        (["explore", "--max-contact-force", "0"], "--max-contact-force 0.0 must be a force in newtons > 0"),
        (["offline", "--max-contact-force", "-3"], "--max-contact-force -3.0 must be a force in newtons > 0"),
    ],
)
def test_bad_tactile_noise_or_force_cap_exits_2_with_one_sentence(argv, message, capsys, tmp_path):
    assert main([*argv, "--out", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "runs").exists()


def test_tactile_noise_and_the_force_cap_reach_the_selection():
    from cli.experiment_args import selection
    from cli.main import build_subcommand_parser

    args = build_subcommand_parser("explore").parse_args(
        ["--tactile-noise", "dead=0.02, gaussian=0.050", "--max-contact-force", "20"]
    )
    chosen = selection(args)
    assert chosen.sensor() == {"tactile_noise": "gaussian=0.05,dead=0.02", "max_contact_force": 20.0}
    assert selection(build_subcommand_parser("offline").parse_args([])).sensor() == {
        "tactile_noise": None,
        "max_contact_force": None,
    }


def test_a_short_noisy_capped_run_records_both_and_resume_with_another_spec_is_refused(capsys, tmp_path):
    import json

    from tacex_dsrl.explore_experiment import run_dir

    common = [
        "explore",
        "--preset",
        "short",
        "--variants",
        "random",
        "--seeds",
        "0",
        "--steps",
        "60",
        "--offline-updates",
        "0",
        "--out",
        str(tmp_path),
    ]
    assert main([*common, "--tactile-noise", "gaussian=0.05", "--max-contact-force", "20"]) == 0
    out = run_dir(tmp_path, "single", "random", 0)
    saved = json.loads((out / "explore.json").read_text())
    assert saved["tactile_noise"] == "gaussian=0.05" and saved["max_contact_force"] == 20.0
    safety = saved["safety"]
    assert safety["max_force"] == 20.0 and safety["enforced"] and safety["steps"] == 60
    assert len(safety["peak_force"]) == safety["episodes"] >= 1
    assert json.loads((out / "sensor.json").read_text()) == {
        "tactile_noise": "gaussian=0.05",
        "max_contact_force": 20.0,
    }
    capsys.readouterr()
    assert main([*common, "--resume", "--tactile-noise", "gaussian=0.1", "--max-contact-force", "20"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "was written with --tactile-noise gaussian=0.05" in err, err
    assert main([*common, "--resume"]) == 2  # a clean sensor is another setting too
    assert json.loads((out / "explore.json").read_text()) == saved
    assert main([*common, "--resume", "--tactile-noise", "gaussian=0.050", "--max-contact-force", "20"]) == 0
