"""Exact tests of the paper's run summary figures, and of the exploration summary's force figures."""

import pytest

from tacex_dsrl.summary import final_return, normalized_auc


def test_constant_curve():
    assert final_return([0, 50, 100], [0.4, 0.4, 0.4], 100) == pytest.approx(0.4)
    assert normalized_auc([0, 50, 100], [0.4, 0.4, 0.4], 100) == pytest.approx(0.4)


def test_linear_ramp_by_hand():
    # success rises linearly from 0 at step 0 to 1 at step 100
    assert normalized_auc([0, 100], [0.0, 1.0], 100) == pytest.approx(0.5)
    # mean of the ramp over [90, 100] is 0.95
    assert final_return([0, 100], [0.0, 1.0], 100) == pytest.approx(0.95)


def test_step_change_inside_the_final_window_is_time_weighted():
    # 0 until step 94, then linear to 1 at step 96, then 1
    steps, rates = [0, 94, 96, 100], [0.0, 0.0, 1.0, 1.0]
    assert final_return(steps, rates, 100) == pytest.approx((1.0 + 4.0) / 10)
    assert normalized_auc(steps, rates, 100) == pytest.approx(5.0 / 100)


def test_unsorted_points_and_errors():
    assert normalized_auc([100, 0], [1.0, 0.0], 100) == pytest.approx(0.5)
    with pytest.raises(ValueError):
        final_return([], [], 100)


# ---- the exploration experiment's summary of the force figures (tacex_dsrl.explore_experiment.summarize) ----


def write_run(root, variant: str, seed: int, safety: dict | None) -> None:
    """One finished exploration run's explore.json, as `explore_one` writes it (only the keys summarize reads)."""
    import json

    from tacex_dsrl import explore_experiment as ex

    out = ex.run_dir(root, "single", variant, seed)
    out.mkdir(parents=True)
    run = {
        "pad_contact_frequency": 0.1 * (seed + 1),
        "grasp_counts": [seed],
        "pad_contact_counts": [2 * seed],
        "pad_contact_curve": [0.0, 0.1],
        "diagnostics": {},
    }
    if safety is not None:
        run["safety"] = safety
    (out / "explore.json").write_text(json.dumps(run))


def stats(peaks: list[float], steps: int, violations: int, interventions: int, cap: float, enforced: bool) -> dict:
    """A ``ForceCap.stats()`` dict."""
    return {
        "max_force": cap,
        "max_taxel_force": cap,
        "enforced": enforced,
        "episodes": len(peaks),
        "steps": steps,
        "interventions": interventions,
        "violations": violations,
        "intervention_rate": interventions / steps,
        "peak_force": peaks,
        "peak_force_max": max(peaks),
        "peak_force_mean": sum(peaks) / len(peaks),
    }


def test_the_exploration_summary_gives_each_row_its_force_figures_over_seeds(tmp_path):
    import json
    import math

    from tacex_dsrl import explore_experiment as ex

    seeds = {0: stats([2.0, 14.0], 60, 6, 5, 10.0, True), 1: stats([4.0, 30.0, 8.0], 90, 3, 3, 10.0, True)}
    for seed, s in seeds.items():
        write_run(tmp_path, "0,1,0", seed, s)
    write_run(tmp_path, "random", 0, stats([1.0], 30, 0, 0, 10.0, False))
    write_run(tmp_path, "random", 1, None)  # written before uncapped runs measured: left out of the safety figures
    write_run(tmp_path, "drq", 0, None)
    cfg = ex.ExperimentConfig(scenes=("single",), variants=("0,1,0", "random", "drq"), seeds=(0, 1))
    ex.summarize(tmp_path, cfg)
    rows = json.loads((tmp_path / "single_summary.json").read_text())["scenes"]["single"]["variants"]
    capped = rows["0,1,0"]["safety"]
    # mean ± s.e. (sample std / sqrt 2) over the two seeds, by hand
    assert capped["peak_force_mean"] == pytest.approx([11.0, math.sqrt((3.0**2 + 3.0**2) / 1) / math.sqrt(2)])
    assert capped["peak_force_max"] == pytest.approx([22.0, 8.0])
    assert capped["violations"] == pytest.approx([4.5, 1.5]) and capped["interventions"] == pytest.approx([4.0, 1.0])
    assert capped["intervention_rate"] == pytest.approx([(5 / 60 + 3 / 90) / 2, (5 / 60 - 3 / 90) / 2])
    assert capped["violation_rate"] == pytest.approx([(6 / 60 + 3 / 90) / 2, (6 / 60 - 3 / 90) / 2])
    assert capped["peak_force_largest"] == 30.0 and capped["n_seeds"] == 2
    assert capped["max_force"] == 10.0 and capped["enforced"] is True
    measured = rows["random"]["safety"]
    assert measured["n_seeds"] == 1 and rows["random"]["n_seeds"] == 2 and measured["enforced"] is False
    assert measured["peak_force_mean"] == [1.0, 0.0] and measured["violations"] == [0.0, 0.0]
    assert "safety" not in rows["drq"]
    table = (tmp_path / "single_table.md").read_text().splitlines()
    header = next(line for line in table if line.startswith("| variant"))
    body = table[table.index(header) + 2 : table.index("", table.index(header))]  # the main table, not the paired one
    line = {row.split(" | ")[0][2:]: row for row in body}
    assert sorted(line) == ["0,1,0", "drq", "random"]
    assert "episode peak force (N)" in header and "violations / interventions per 1k steps" in header
    assert line["0,1,0"].endswith("| 11.00 ± 3.00 (max 30.0) | 66.7 ± 33.3 / 58.3 ± 25.0 at 10 N |")
    assert line["drq"].endswith("| – | – |") and header.count("|") == line["drq"].count("|")


def test_the_exploration_summary_pairs_the_2h_of_110_against_010_by_seed(tmp_path):
    import dataclasses
    import json
    import math

    from tacex_dsrl import explore_experiment as ex

    values = {("0,1,0", 0): (2.0, 1.5), ("0,1,0", 1): (1.0, 1.0), ("0,1,0", 2): (3.0, 1.0), ("1,1,0", 0): (1.5, 1.0)}
    values[("1,1,0", 1)] = (3.0, 2.0)  # seed 2 of (1,1,0) has not run: only seeds 0 and 1 pair
    for (variant, seed), (contact, grasps) in values.items():
        write_run(tmp_path, variant, seed, None)
        path = ex.run_dir(tmp_path, "single", variant, seed) / "explore.json"
        run = json.loads(path.read_text())
        path.write_text(json.dumps({**run, "effective_objects_contact": contact, "effective_objects": grasps}))
    cfg = ex.ExperimentConfig(scenes=("single",), variants=("0,1,0", "1,1,0"), seeds=(0, 1, 2))
    block = ex.summarize(tmp_path, cfg)["scenes"]["single"]["paired_diversity"]
    contact = block["effective_objects_contact"]
    assert contact["seeds"] == [0, 1] and contact["per_seed"] == [[1.5, 2.0], [3.0, 1.0]]
    # differences -0.5 and +2.0: mean 0.75, s.e. = sample std / sqrt 2 = 1.25
    assert contact["difference"] == pytest.approx([0.75, math.sqrt(2 * 1.25**2) / math.sqrt(2)])
    assert block["effective_objects"]["difference"] == pytest.approx([0.25, 0.75])
    table = (tmp_path / "single_table.md").read_text()
    assert "| 2^H pad contacts | [0, 1] | 1.50 / 2.00, 3.00 / 1.00 | +0.750 ± 1.250 |" in table
    for variant in ("0,1,0", "1,1,0"):  # one object: 2^H is 1 by definition, no diversity section
        write_run(tmp_path / "one", variant, 0, None)
        path = ex.run_dir(tmp_path / "one", "single", variant, 0) / "explore.json"
        path.write_text(json.dumps({**json.loads(path.read_text()), "objects": ["cube"], "effective_objects": 1.0}))
    one = ex.summarize(tmp_path / "one", dataclasses.replace(cfg, seeds=(0,)))
    assert one["scenes"]["single"]["paired_diversity"] == {}
    write_run(tmp_path / "alone", "0,1,0", 0, None)  # no (1,1,0): no diversity section
    alone = ex.summarize(tmp_path / "alone", dataclasses.replace(cfg, seeds=(0,)))
    assert alone["scenes"]["single"]["paired_diversity"] == {}
    assert "in 2^H" not in (tmp_path / "alone" / "single_table.md").read_text()
