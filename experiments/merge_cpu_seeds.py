"""The section 4.1 CPU tables with seeds from two sources: the snapshot's runs and later runs' own files.

The ``explore_cpu_v3`` runs came from one snapshot of the code. Their run
directories did not outlive the machine they ran on; what was committed is
the summaries. Most variants gained one seed per commit of
``<scene>_summary.json``, so each such seed's metrics are recovered exactly by
differencing the summaries in git history (``x_new = n * mean_n - sum of the
seeds known before``; summed counts likewise, curves are stored per seed).
Each recovered seed is checked: its pad contact must equal the mean of the
last 20% of its own curve. Seeds that entered together (random 0-2, single
(0,1,0) and (0,0,1) 0-1) cannot be separated; their rows stay as committed,
and only their per-seed pad contact (from the curves, exact) enters the
paired differences.

Later runs (made at a later commit, e.g. after the machine was reset) are
read from their own ``explore.json`` / ``offline.json`` under ``--runs``
(layout ``<scene>/<variant>/seed<k>/``, as ``tacex-dsrl explore`` writes it).
A variant that has later seeds gets its row recomputed over the recovered
snapshot seeds and the later ones; the row's ``provenance`` says which seed
came from where. Writes ``<scene>_summary.json`` and ``<scene>_table.md`` to
``--out`` and prints the tables.

Usage:
    python experiments/merge_cpu_seeds.py --runs experiments/results/explore_cpu_v3/per_run \\
        --snapshot 3523a79 --out experiments/results/explore_cpu_v3
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tacex_dsrl import explore_experiment as ex  # noqa: E402
from tacex_dsrl.plots import plot_all  # noqa: E402

SUMMARY = "experiments/results/explore_cpu_v3/{scene}_summary.json"
TAIL_WINDOWS = 6  # last 20% of 60k steps in windows of 2000 (the cpu preset)


def history(scene: str, until: str) -> list[tuple[str, dict]]:
    """(commit, summary) of every commit of the scene's summary up to ``until``, oldest first."""
    path = SUMMARY.format(scene=scene)
    log = subprocess.run(["git", "log", "--reverse", "--format=%h", until, "--", path], capture_output=True, text=True)
    commits = log.stdout.split()
    if log.returncode or not commits:
        raise SystemExit(f"--snapshot {until!r}: no commit of {path} up to it; give a commit of this repository's main")
    out = []
    for c in commits:
        text = subprocess.run(["git", "show", f"{c}:{path}"], capture_output=True, text=True, check=True).stdout
        out.append((c, json.loads(text)["scenes"][scene]))
    return out


def tail_pad(curve: list[float]) -> float:
    """Pad contact over the last 20% of a 60k-step run, from its curve."""
    return float(np.mean(curve[-TAIL_WINDOWS:]))


def difference(row: dict, known: dict[int, dict], seed: int) -> dict:
    """The metrics of ``seed``, the one seed of ``row`` not in ``known``."""
    n = row["n_seeds"]
    rec: dict = {}
    for key in ex.SUMMARY_KEYS:
        others = [r[key] for r in known.values() if key in r]
        if key in row and len(others) == n - 1:
            rec[key] = n * row[key][0] - sum(others)
    for key in ("grasp_counts", "pad_contact_counts"):
        rec[key] = (np.asarray(row[key]) - np.sum([r[key] for r in known.values()], axis=0)).tolist()
    rec["pad_contact_curve"] = row["curves"][sorted(row["seeds"]).index(seed)]
    mods: dict = {}
    for mod, vals in row.get("modalities", {}).items():
        for key, (mean, _) in vals.items():
            others = [r["diagnostics"]["modalities"][mod][key] for r in known.values()]
            mods.setdefault(mod, {})[key] = n * mean - sum(others)
    if mods:
        rec["diagnostics"] = {"modalities": mods}
    if abs(rec["pad_contact_frequency"] - tail_pad(rec["pad_contact_curve"])) > 1e-9:
        raise SystemExit(f"seed {seed}: recovered pad contact disagrees with its curve (history not additive)")
    return rec


def fill_late_keys(row: dict, have: dict[int, dict], where: str) -> None:
    """A commit that added no seed: checks the row against the known seeds and fills a key one seed lacked.

    A run's offline phase could land in a later commit than its exploration
    (its ``final_return`` and ``relabelled_reward_sum`` then appear without a
    new seed); the row's mean then covers every seed, so the one seed without
    the key is recovered by differencing as a new seed is.
    """
    mean = np.mean([r["pad_contact_frequency"] for r in have.values()])
    if abs(mean - row["pad_contact_frequency"][0]) > 1e-9:
        raise SystemExit(f"{where}: the row changed without a new seed")
    n = row["n_seeds"]
    for key in ex.SUMMARY_KEYS:
        missing = [s for s, r in have.items() if key not in r]
        if key in row and len(missing) == 1:
            have[missing[0]][key] = n * row[key][0] - sum(r[key] for r in have.values() if key in r)


def recover(scene: str, until: str) -> tuple[dict[str, dict[int, dict]], dict]:
    """Seeds recovered exactly from the summaries' history, and the summary at ``until``."""
    known: dict[str, dict[int, dict]] = {}
    block: dict = {}
    for commit, block in history(scene, until):
        for variant, row in block["variants"].items():
            have = known.setdefault(variant, {})
            new = [s for s in row["seeds"] if s not in have]
            if len(new) == 1 and set(row["seeds"]) - set(new) == set(have):
                have[new[0]] = {**difference(row, have, new[0]), "recovered_from": commit}
            elif not new and set(have) == set(row["seeds"]):
                fill_late_keys(row, have, f"{scene} {variant} at {commit}")
    return known, block


def merge(scene: str, until: str, runs_root: Path) -> dict:
    """The scene's summary block with the later runs under ``runs_root`` merged in."""
    known, block = recover(scene, until)
    rows = dict(block["variants"])
    later: dict[str, dict[int, dict]] = {}
    for vdir in sorted((runs_root / scene).glob("*")) if (runs_root / scene).exists() else []:
        for sdir in sorted(vdir.glob("seed*")):
            run = ex.read_run(sdir)
            if run:
                later.setdefault(ex.as_variant(run["variant"]).name, {})[int(sdir.name[4:])] = run
    pad = {v: dict(zip(sorted(r["seeds"]), map(tail_pad, r["curves"]), strict=True)) for v, r in rows.items()}
    seed_runs = {v: dict(runs) for v, runs in known.items()}
    for variant, runs in later.items():
        snap = rows.get(variant, {}).get("seeds", [])
        if set(snap) & set(runs) or set(snap) - set(known.get(variant, {})):
            raise SystemExit(f"{scene} {variant}: later seeds {sorted(runs)} clash with the snapshot's {snap}")
        merged = {**{s: known[variant][s] for s in snap}, **runs}
        rows[variant] = {
            **ex.summary_row(merged),
            "provenance": {str(s): known[variant][s]["recovered_from"] if s in snap else "later run" for s in merged},
        }
        seed_runs[variant] = merged
        pad[variant] = {s: r["pad_contact_frequency"] for s, r in merged.items()}
    complete = {v: r for v, r in seed_runs.items() if v in ("0,1,0", "1,1,0")}
    return {"variants": rows, "paired": ex.paired(pad), "paired_diversity": ex.paired_diversity(complete)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, required=True, help="root of the later runs' files")
    parser.add_argument("--snapshot", default="3523a79", help="last commit of the snapshot's summaries")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--scenes", default="single,multi")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for scene in args.scenes.split(","):
        one = {"config": {"merged_from": {"snapshot": args.snapshot, "runs": str(args.runs)}}, "scenes": {}}
        one["scenes"][scene] = merge(scene, args.snapshot, args.runs)
        (args.out / f"{scene}_summary.json").write_text(json.dumps(one, indent=1))
        table = ex.format_table(one) + provenance_lines(one["scenes"][scene])
        (args.out / f"{scene}_table.md").write_text(table)
        plot_all(one, args.out, window=2000)
        print(table)


def provenance_lines(block: dict) -> str:
    """Markdown: which seeds of the recomputed rows came from the snapshot (and which commit) or a later run."""
    lines = [
        f"- {variant}: " + ", ".join(f"seed {s} {src}" for s, src in row["provenance"].items())
        for variant, row in block["variants"].items()
        if "provenance" in row
    ]
    if not lines:
        return ""
    return "\nSeeds of the recomputed rows (snapshot seeds: the commit their summary recovered them from):\n\n" + (
        "\n".join(lines) + "\n"
    )


if __name__ == "__main__":
    main()
