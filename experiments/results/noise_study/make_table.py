"""The tactile corruption study's table (Markdown + CSV) and figure, from the runs and the gain benchmark's rows.

Reads every exploration run under ``--runs`` (``<condition>/single/<variant>/seed<N>/explore.json``, as
``experiments/noise_study.sh`` writes them) and the rows of ``benchmarks/tactile_noise_gain.py --json``. Per
condition: pad contact over the last 20% of steps for (0,1,0) and random (mean ± s.e. over seeds, s.e. =
sample std / sqrt(n)), their paired per-seed difference, the (0,1,0) runs' own tactile sigma contact/free
(``diagnostics``), and for Gaussian conditions the benchmark's sigma ratio and AUC at that level and arm. A
second table pairs each denoised condition with its raw twin, seed by seed.

Usage:
    python experiments/results/noise_study/make_table.py --runs /work/noise-runs \\
        --gain experiments/results/noise_study/gain_rows.json --out experiments/results/noise_study
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))  # the repository root, for tasks.tactile_noise
from tasks.tactile_noise import parse_noise_spec  # noqa: E402

ORDER = ["clean", "g0.01", "g0.03", "g0.1", "g0.03+dn4", "g0.1+dn4", "drift0.003", "drift0.003+dn4", "dead0.25"]


def mean_se(values: list[float]) -> tuple[float, float, int]:
    """Mean, standard error (sample std / sqrt(n); nan for one value) and n."""
    v = np.asarray(values, float)
    if not len(v):
        return float("nan"), float("nan"), 0
    return float(v.mean()), float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else float("nan"), len(v)


def fmt(m: tuple[float, float, int], digits: int = 3, sign: bool = False) -> str:
    mean, se, n = m
    if not n:
        return "–"
    text = f"{mean:+.{digits}f}" if sign else f"{mean:.{digits}f}"
    return text + (f" ± {se:.{digits}f}" if n > 1 else " (1 seed)")


def load_runs(root: Path) -> dict[str, dict]:
    """``{condition: {"spec": str, "variants": {variant: {seed: explore.json}}}}``."""
    out: dict[str, dict] = {}
    for path in sorted(root.glob("*/single/*/seed*/explore.json")):
        run = json.loads(path.read_text())
        cond = path.parts[-5]
        entry = out.setdefault(cond, {"spec": run.get("tactile_noise") or "none", "variants": {}})
        entry["variants"].setdefault(run["variant"], {})[int(run["seed"])] = run
    return out


def sigma_ratio(run: dict) -> float | None:
    tac = run.get("diagnostics", {}).get("modalities", {}).get("tactile")
    return tac["sigma_contact"] / tac["sigma_free"] if tac else None


def bench_rows(rows: list[dict], spec: str) -> dict[str, tuple]:
    """The benchmark's sigma ratio and AUC (mean, se, n) for a pure Gaussian (+ denoise) spec, else {}."""
    cfg = parse_noise_spec(spec)
    if cfg.gain or cfg.drift or cfg.dead or cfg.saturate is not None:
        return {}
    arm = f"denoise={cfg.denoise:g}" if cfg.denoise and cfg.gaussian else "raw"  # no noise: the denoiser passes all
    match = [r for r in rows if abs(r["noise"] - cfg.gaussian) < 1e-12 and r["arm"] == arm]
    return {k: mean_se([r[k] for r in match]) for k in ("sigma ratio", "AUC")} if match else {}


def condition_row(cond: str, entry: dict, gain: list[dict]) -> dict:
    tac, rnd = entry["variants"].get("0,1,0", {}), entry["variants"].get("random", {})
    paired = sorted(set(tac) & set(rnd))
    ratios = [r for r in (sigma_ratio(tac[s]) for s in sorted(tac)) if r is not None]
    return {
        "condition": cond,
        "spec": entry["spec"],
        "seeds": sorted(tac),
        "tactile": mean_se([tac[s]["pad_contact_frequency"] for s in sorted(tac)]),
        "random": mean_se([rnd[s]["pad_contact_frequency"] for s in sorted(rnd)]),
        "difference": mean_se([tac[s]["pad_contact_frequency"] - rnd[s]["pad_contact_frequency"] for s in paired]),
        "explore sigma ratio": mean_se(ratios),
        **{f"bench {k}": v for k, v in bench_rows(gain, entry["spec"]).items()},
    }


def denoise_pairs(runs: dict[str, dict]) -> list[dict]:
    """Each ``X+dn4`` condition against ``X``: (0,1,0) pad contact and sigma ratio, paired by seed."""
    out = []
    for cond in runs:
        raw = cond.split("+dn")[0]
        if "+dn" not in cond or raw not in runs:
            continue
        a, b = runs[cond]["variants"].get("0,1,0", {}), runs[raw]["variants"].get("0,1,0", {})
        seeds = sorted(set(a) & set(b))
        out.append(
            {
                "condition": cond,
                "against": raw,
                "seeds": seeds,
                "pad contact": mean_se([a[s]["pad_contact_frequency"] - b[s]["pad_contact_frequency"] for s in seeds]),
                "sigma ratio": mean_se([(sigma_ratio(a[s]) or np.nan) - (sigma_ratio(b[s]) or np.nan) for s in seeds]),
            }
        )
    return out


COLUMNS = [
    ("tactile", "pad contact (0,1,0)", 3),
    ("random", "pad contact random", 3),
    ("difference", "paired (0,1,0) − random", 3),
    ("explore sigma ratio", "σ^ι contact/free, (0,1,0) runs", 2),
    ("bench sigma ratio", "σ^ι contact/free, benchmark", 2),
    ("bench AUC", "AUC, benchmark", 3),
]


def write_tables(rows: list[dict], pairs: list[dict], out: Path) -> str:
    head = "| condition | --tactile-noise | seeds | " + " | ".join(c[1] for c in COLUMNS) + " |"
    lines = [head, "|" + "---|" * (3 + len(COLUMNS))]
    for r in rows:
        cells = [fmt(r[k], d, sign=k == "difference") if k in r else "–" for k, _, d in COLUMNS]
        lines.append(
            f"| {r['condition']} | `{r['spec']}` | {','.join(map(str, r['seeds']))} | " + " | ".join(cells) + " |"
        )
    if pairs:
        lines += ["", "Denoised minus raw, (0,1,0) runs paired by seed:", ""]
        lines += [
            "| condition | against | seeds | pad contact difference | σ^ι contact/free difference |",
            "|---|---|---|---|---|",
        ]
        for p in pairs:
            lines.append(
                f"| {p['condition']} | {p['against']} | {','.join(map(str, p['seeds']))} | "
                f"{fmt(p['pad contact'], 3, True)} | {fmt(p['sigma ratio'], 2, True)} |"
            )
    text = "\n".join(lines) + "\n"
    (out / "table.md").write_text(text)
    with open(out / "table.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            ["condition", "spec", "seeds"]
            + [f"{k} {s}".replace(" ", "_") for k, *_ in COLUMNS for s in ("mean", "se", "n")]
        )
        for r in rows:
            w.writerow(
                [r["condition"], r["spec"], " ".join(map(str, r["seeds"]))]
                + [x for k, *_ in COLUMNS for x in r.get(k, ("", "", 0))]
            )
    return text


def plot(rows: list[dict], gain: list[dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    levels = sorted({r["noise"] for r in gain} | {0.0, 0.01, 0.03, 0.1})
    x = np.arange(len(levels))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for arm, style in (("raw", "o-"), ("denoise=4", "s--")):
        for ax, key in zip(axes[:2], ("sigma ratio", "AUC")):
            pts = [
                (i, mean_se([r[key] for r in gain if r["noise"] == lv and r["arm"] == (arm if lv else "raw")]))
                for i, lv in enumerate(levels)
            ]
            pts = [(i, m) for i, m in pts if m[2]]
            if pts:
                ax.errorbar(
                    [i + (0.04 if arm != "raw" else 0.0) for i, _ in pts],  # side by side where they coincide
                    [m[0] for _, m in pts],
                    [0 if np.isnan(m[1]) else m[1] for _, m in pts],
                    fmt=style,
                    capsize=3,
                    label=f"{arm} (benchmark)",
                )
    by_cond = {r["condition"]: r for r in rows}
    series = [
        (2, "(0,1,0) raw", "tactile", "", "o-"),
        (2, "(0,1,0) denoise=4", "tactile", "+dn4", "s--"),
        (2, "random", "random", "", "^:"),
        (0, "raw ((0,1,0) exploration runs)", "explore sigma ratio", "", "o:"),
        (0, "denoise=4 ((0,1,0) exploration runs)", "explore sigma ratio", "+dn4", "s:"),
    ]
    for panel, label, key, suffix, style in series:
        conds = [(i, "clean" if not lv else f"g{lv:g}{suffix}") for i, lv in enumerate(levels)]
        pts = [(i, by_cond[c][key]) for i, c in conds if c in by_cond and by_cond[c][key][2]]
        if pts:
            axes[panel].errorbar(
                [i + 0.04 * bool(suffix) for i, _ in pts],
                [m[0] for _, m in pts],
                [0 if np.isnan(m[1]) else m[1] for _, m in pts],
                fmt=style,
                capsize=3,
                label=label,
                alpha=0.8 if panel == 0 else 1.0,
            )
    axes[0].axhline(1.0, color="grey", lw=0.8)
    axes[1].axhline(0.5, color="grey", lw=0.8)
    titles = (
        "σ^ι(contact) / σ^ι(free)",
        "AUC P(bonus contact > bonus free)",
        "pad contact, last 20% of 4000 steps (explore --preset short)",
    )
    for ax, title in zip(axes, titles):
        ax.set_xticks(x, [f"{lv:g}" for lv in levels])
        ax.set_xlabel("Gaussian tactile noise std per taxel (N; levels evenly spaced)")
        ax.set_title(title, fontsize=10)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle(
        "Tactile curiosity under sensor noise, raw and behind the calibrated deadband denoiser "
        "(explore/single; mean ± s.e. over seeds)",
        fontsize=11,
    )
    fig.tight_layout()
    fig.savefig(out / "noise_study.png", dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=Path("/work/noise-runs"))
    parser.add_argument("--gain", type=Path, default=Path(__file__).with_name("gain_rows.json"))
    parser.add_argument("--out", type=Path, default=Path(__file__).parent)
    args = parser.parse_args()
    runs = load_runs(args.runs)
    gain = json.loads(args.gain.read_text()) if args.gain.exists() else []
    conds = [c for c in ORDER if c in runs] + sorted(c for c in runs if c not in ORDER)
    rows = [condition_row(c, runs[c], gain) for c in conds]
    text = write_tables(rows, denoise_pairs({c: runs[c] for c in conds}), args.out)
    plot(rows, gain, args.out)
    print(text + f"\nwrote {args.out}/table.md, table.csv, noise_study.png")


if __name__ == "__main__":
    main()
