"""The report of benchmarks/es_vs_grpo.py's runs: held-out accuracy against machine CPU-seconds
and against completions generated (mean and range over seeds, a PNG), and each arm's final
accuracy over seeds as IQM with a 95 % stratified-bootstrap interval and the probability that
one arm improves on the other, through rliable (es_ray.analysis.aggregate, as `es-ray compare
--algorithm` computes them).

    python benchmarks/es_vs_grpo_report.py DIR [--png OUT.png] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import library as rly
    from rliable import metrics

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dir", type=Path)
    p.add_argument("--png", type=Path)
    p.add_argument("--json", type=Path)
    p.add_argument("--reps", type=int, default=20_000)
    args = p.parse_args(argv)
    rows = json.loads((args.dir / "summary.json").read_text())
    arms = sorted({r["arm"] for r in rows})
    finals = {a: np.array([[r["final_accuracy"]] for r in rows if r["arm"] == a]) for a in arms}
    iqm = lambda x: np.array([metrics.aggregate_iqm(x)])  # noqa: E731  (rliable's aggregate function form)
    points, intervals = rly.get_interval_estimates(finals, iqm, reps=args.reps)
    report = {"arms": {}, "probability_of_improvement": {}}
    for a in arms:
        spent = [r for r in rows if r["arm"] == a]
        report["arms"][a] = {
            "seeds": len(spent),
            "final_accuracy": [r["final_accuracy"] for r in spent],
            "start_accuracy": spent[0]["curve"][0]["accuracy"],
            "iqm": float(points[a][0]),
            "iqm_95": [float(intervals[a][0][0]), float(intervals[a][1][0])],
            "wall_s": float(np.median([r["wall_s"] for r in spent])),
            "cpu_s": float(np.median([r["cpu_s"] for r in spent])),
            "completions": float(np.median([r["curve"][-1]["completions"] for r in spent])),
        }
    for a in arms:
        for b in arms:
            if a < b:
                pairs = {f"{a},{b}": (finals[a], finals[b])}
                poi, ci = rly.get_interval_estimates(pairs, metrics.probability_of_improvement, reps=args.reps)
                report["probability_of_improvement"][f"P({a} > {b})"] = {
                    "point": float(np.ravel(poi[f"{a},{b}"])[0]),
                    "95": [float(v) for v in np.ravel(ci[f"{a},{b}"])[:2]],
                }
    print(json.dumps(report, indent=1))
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")
    if args.png:
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
        for a in arms:
            curves = [r["curve"] for r in rows if r["arm"] == a]
            for ax, x in zip(axes, ("cpu_s", "completions"), strict=True):
                grid = np.linspace(0, min(c[-1][x] for c in curves), 50)
                ys = np.array([np.interp(grid, [q[x] for q in c], [q["accuracy"] for q in c]) for c in curves])
                ax.plot(grid, ys.mean(0), label=f"{a} ({len(curves)} seeds)")
                ax.fill_between(grid, ys.min(0), ys.max(0), alpha=0.2)
        axes[0].set_xlabel("machine CPU-seconds")
        axes[1].set_xlabel("completions generated")
        for ax in axes:
            ax.set_ylabel("held-out accuracy")
            ax.grid(alpha=0.3)
        axes[0].legend()
        fig.tight_layout()
        fig.savefig(args.png, dpi=110)
    return 0


if __name__ == "__main__":
    sys.exit(main())
