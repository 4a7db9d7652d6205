#!/usr/bin/env bash
# The force-cap safety figure (issue 14, section 2): TacEx (0,1,0) exploration of explore/single at the main
# job's budget (preset short: 4000 steps, 30-step episodes, hand right above the cube), 3 seeds, without the
# cap and with --max-contact-force CAP; then the peak-force distribution and pad-contact frequency of both.
# Resumable: every explore call is --resume (finished runs are skipped), so re-running continues where it stopped.
# Two workers at once (the machine has 2 cores). Runs go under OUT (not in the repo); the figure, table and CSV
# land in experiments/results/safety/.
# Usage: bash experiments/safety_study.sh [OUT, default /work/safety-runs] [CAP newtons, default 10]
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${1:-/work/safety-runs}"
CAP="${2:-10}"
PY="${PYTHON:-.venv/bin/python}"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
mkdir -p "$OUT"

explore() {  # explore <condition dir> <seed> [cap args...]
  local dir="$1" seed="$2"; shift 2
  "$PY" -m cli.main explore --preset short --variants "0,1,0" --seeds "$seed" --out "$OUT/$dir" --resume "$@" \
    > "$OUT/$dir-seed$seed.log" 2>&1
}

# uncapped first (the cap level is read off its peak-force distribution), two runs at a time; a failed run stops
# the script (its log is $OUT/<condition>-seed<S>.log)
explore uncapped 0 & a=$!; explore uncapped 1 & b=$!; wait "$a"; wait "$b"
explore uncapped 2 & a=$!; explore "cap$CAP" 0 --max-contact-force "$CAP" & b=$!; wait "$a"; wait "$b"
explore "cap$CAP" 1 --max-contact-force "$CAP" & a=$!; explore "cap$CAP" 2 --max-contact-force "$CAP" & b=$!
wait "$a"; wait "$b"
# one last call per condition finds nothing left to run and writes the summary over all seeds
explore uncapped 0,1,2
explore "cap$CAP" 0,1,2 --max-contact-force "$CAP"

"$PY" - "$OUT/uncapped" "$OUT/cap$CAP" "$CAP" experiments/results/safety <<'PY'
"""Per-episode peak force, violations, interventions and pad contact of both conditions: figure, table, CSVs.

Peak force per episode is read from each run's kept buffer (buffer.safetensors: the tactile map after every step,
float16) the same way for both conditions: the largest summed normal force over both pads in the episode. For the
capped runs the cap's own figures (explore.json "safety": per-episode peaks, violations, interventions, read from the
float32 sensor) are reported beside them, and the two peak series are compared (they should agree to float16).
"""
import csv
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from policies.export import exploration_episodes
from tacex_dsrl.replay import ReplayBuffer

uncapped, capped, cap, out = Path(sys.argv[1]), Path(sys.argv[2]), float(sys.argv[3]), Path(sys.argv[4])
out.mkdir(parents=True, exist_ok=True)


def run_figures(run: Path) -> dict:
    buffer = ReplayBuffer.load(run / "buffer.safetensors")
    f = buffer.fields
    peaks, taxel_peaks, violations, steps = [], [], 0, 0
    for idx in exploration_episodes(buffer):
        maps = np.concatenate([f["obs/tactile"][idx[:1]], f["next_obs/tactile"][idx]]).astype(np.float64)
        total = maps[..., 0].sum(axis=(1, 2))
        taxel = np.sqrt((maps**2).sum(-1)).max(axis=(1, 2))
        peaks.append(float(total.max()))
        taxel_peaks.append(float(taxel.max()))
        violations += int(((total[1:] > cap) | (taxel[1:] > cap)).sum())
        steps += len(idx)
    explore = json.loads((run / "explore.json").read_text())
    safety = explore.get("safety")
    return {
        "seed": explore["seed"],
        "steps": steps,
        "episodes": len(peaks),
        "peaks": np.array(peaks),
        "taxel_peaks": np.array(taxel_peaks),
        "violations": violations,
        "interventions": safety["interventions"] if safety else 0,
        "cap_peaks": np.array(safety["peak_force"]) if safety else None,
        "cap_violations": safety["violations"] if safety else None,
        "pad_contact": explore["pad_contact_frequency"],
        "pad_contact_all": explore["pad_contact_frequency_all"],
        "max_contact_force": explore.get("max_contact_force"),
    }


def runs(root: Path) -> list[dict]:
    found = sorted(root.glob("single/*/seed*/explore.json"))
    if not found:
        sys.exit(f"no finished runs under {root}")
    return [run_figures(p.parent) for p in found]


def mean_se(values) -> tuple[float, float]:
    v = np.asarray(values, np.float64)
    return float(v.mean()), float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0


conditions = {"uncapped": runs(uncapped), f"capped at {cap:g} N": runs(capped)}
for name, rs in conditions.items():
    for r in rs:
        if r["cap_peaks"] is not None:  # the cap's own per-episode peaks against the buffer's (float16) reading
            gap = np.abs(r["cap_peaks"][: len(r["peaks"])] - r["peaks"]).max()
            print(f"{name} seed {r['seed']}: buffer vs ForceCap per-episode peak, max |difference| {gap:.3f} N")

# per-run and per-episode CSVs
with open(out / "safety_runs.csv", "w", newline="") as fh:
    w = csv.writer(fh)
    w.writerow(["condition", "seed", "steps", "episodes", "peak_force_mean", "peak_force_p95", "peak_force_max",
                "episodes_over_cap", "violations", "interventions", "pad_contact_last20", "pad_contact_all"])
    for name, rs in conditions.items():
        for r in rs:
            p = r["peaks"]
            w.writerow([name, r["seed"], r["steps"], r["episodes"], f"{p.mean():.3f}", f"{np.percentile(p, 95):.3f}",
                        f"{p.max():.3f}", f"{(p > cap).mean():.4f}", r["violations"], r["interventions"],
                        f"{r['pad_contact']:.4f}", f"{r['pad_contact_all']:.4f}"])
with open(out / "safety_episodes.csv", "w", newline="") as fh:
    w = csv.writer(fh)
    w.writerow(["condition", "seed", "episode", "peak_force", "peak_taxel_force"])
    for name, rs in conditions.items():
        for r in rs:
            for k, (p, t) in enumerate(zip(r["peaks"], r["taxel_peaks"])):
                w.writerow([name, r["seed"], k, f"{p:.4f}", f"{t:.4f}"])

# the table: mean ± s.e. over seeds of each run's figure
rows = []
for name, rs in conditions.items():
    def cell(key_fn, fmt="{:.2f}"):
        m, se = mean_se([key_fn(r) for r in rs])
        return f"{fmt.format(m)} ± {fmt.format(se)}"
    pooled = np.concatenate([r["peaks"] for r in rs])
    rows.append([
        name, str(len(rs)), str(len(pooled)),
        cell(lambda r: r["peaks"].mean()),
        f"{np.median(pooled):.2f} / {np.percentile(pooled, 95):.2f} / {pooled.max():.2f}",
        cell(lambda r: (r["peaks"] > cap).mean(), "{:.3f}"),
        cell(lambda r: 1000 * r["violations"] / r["steps"], "{:.1f}"),
        cell(lambda r: 1000 * r["interventions"] / r["steps"], "{:.1f}"),
        cell(lambda r: r["pad_contact"], "{:.3f}"),
        cell(lambda r: r["pad_contact_all"], "{:.3f}"),
    ])
head = ["condition", "seeds", "episodes", "peak force mean (N)", "pooled median / p95 / max (N)",
        f"episodes peaking over {cap:g} N", "violations per 1000 steps", "interventions per 1000 steps",
        "pad contact, last 20%", "pad contact, all steps"]
table = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + ["| " + " | ".join(r) + " |" for r in rows]
(out / "safety_table.md").write_text(
    f"TacEx (0,1,0) exploration of explore/single, preset short (4000 steps, 30-step episodes), with and without "
    f"--max-contact-force {cap:g}. Peak force: the largest summed normal pad force of an episode. ± is the standard "
    "error over seeds; violations: steps whose reading exceeded the cap (summed or any taxel).\n\n"
    + "\n".join(table) + "\n"
)
print("\n".join(table))

# the figure: histogram of the episodes with pad force, survival curve of the episode peak, pad-contact bars
colors = {"uncapped": "tab:red"}
fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
pooled = {name: np.concatenate([r["peaks"] for r in rs]) for name, rs in conditions.items()}
bins = np.linspace(0, max(p.max() for p in pooled.values()) * 1.02 + 1e-6, 33)
for name, p in pooled.items():
    c = colors.get(name, "tab:blue")
    touched = p[p > 0]
    axes[0].hist(touched, bins=bins, histtype="step", lw=2, color=c, label=f"{name}: {len(touched)} of {len(p)} episodes")
    for r in conditions[name]:
        x = np.sort(r["peaks"])
        axes[1].step(x, 1 - np.arange(1, len(x) + 1) / len(x), where="post", color=c, alpha=0.35, lw=1)
    x = np.sort(p)
    axes[1].step(x, 1 - np.arange(1, len(x) + 1) / len(x), where="post", color=c, lw=2.2,
                 label=f"{name} (pooled; thin: each seed)")
for ax in axes[:2]:
    ax.axvline(cap, color="k", ls="--", lw=1, label=f"cap {cap:g} N")
    ax.set_xlabel("episode peak of the summed normal pad force (N)")
axes[0].set_ylabel("episodes (only those with pad force > 0)")
axes[0].set_title("peak force of the episodes that touched")
axes[1].set_yscale("log")
axes[1].set_ylim(1 / (2 * max(len(p) for p in pooled.values())), 1)
axes[1].set_ylabel("fraction of episodes with peak > x")
axes[1].set_title("tail of the episode peak force")
axes[0].legend(fontsize=8)
axes[1].legend(fontsize=8, loc="upper right")
names = list(conditions)
metrics_shown = [("pad_contact", "last 20% of steps"), ("pad_contact_all", "all steps")]
width = 0.8 / len(names)
for k, n in enumerate(names):
    c = colors.get(n, "tab:blue")
    stats = [mean_se([r[key] for r in conditions[n]]) for key, _ in metrics_shown]
    xs = np.arange(len(metrics_shown)) + (k - (len(names) - 1) / 2) * width
    axes[2].bar(xs, [m for m, _ in stats], width * 0.95, yerr=[se for _, se in stats], capsize=4, color=c,
                alpha=0.8, label=n)
    for x, (key, _) in zip(xs, metrics_shown):
        vals = [r[key] for r in conditions[n]]
        axes[2].plot([x] * len(vals), vals, "k.", ms=5)
axes[2].set_xticks(np.arange(len(metrics_shown)), [label for _, label in metrics_shown])
axes[2].set_ylabel("pad-contact frequency (mean ± s.e.; dots: seeds)")
axes[2].set_title("interaction: the cost of safety")
axes[2].legend(fontsize=8)
fig.suptitle(f"TacEx (0,1,0) exploration, explore/single, 4000 steps x {len(conditions['uncapped'])} seeds: "
             f"without and with --max-contact-force {cap:g}")
fig.tight_layout()
fig.savefig(out / "safety_peak_force.png", dpi=120)
print(f"wrote {out}/safety_peak_force.png, safety_table.md, safety_runs.csv, safety_episodes.csv")
PY
