"""`python -m es_ray.compare`: evaluations side by side.

    python -m es_ray.compare A.json B.json [...]
    python -m es_ray.compare --algorithm canonical C1.json C2.json ... --algorithm openai O1.json ... \
                             --random R_PONG.json R_QBERT.json ... [--human GAME=SCORE] [--reps 50000]

The first form is the paper's Table 1: mean ± std of every evaluation, the best mean in bold,
and for every evaluation after the first the two-sided Mann–Whitney U test against the first
(scipy.stats.mannwhitneyu); p < 0.05 is marked †. The second compares algorithms over several
runs and games as Agarwal et al. (2021) recommend (`es_ray.aggregate`, with rliable), and adds
the paper's row-wise per-game table.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from scipy.stats import mannwhitneyu

from .cli import ArgParser, fail
from .config import ConfigError

SIGNIFICANT = 0.05


def load_eval(path: str) -> dict:
    p = Path(path)
    try:
        data = json.loads(p.read_text())
        returns = [float(x) for x in data["returns"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(
            path, f"not an evaluation file ({type(exc).__name__})", "JSON written by python -m es_ray.evaluate"
        ) from None
    if not returns:
        raise ConfigError(path, "holds no returns", "an evaluation with at least one episode")
    name = f"{p.parent.name}/{p.stem}" if p.stem.startswith("evaluation") else p.stem  # the default names
    return {"name": name, "env": data.get("env", "?"), "returns": np.array(returns)}


def u_test(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    if np.all(a == a[0]) and np.all(b == b[0]) and a[0] == b[0]:
        return float(len(a) * len(b) / 2), 1.0  # identical constants: no difference at all
    res = mannwhitneyu(a, b, alternative="two-sided")
    return float(res.statistic), float(res.pvalue)


def table(evals: list[dict]) -> str:
    means = [e["returns"].mean() for e in evals]
    best = int(np.argmax(means))
    base = evals[0]
    head = ["env"] + [f"{e['name']} (n={len(e['returns'])})" for e in evals]
    head += [f"p: {e['name']} vs {base['name']}" for e in evals[1:]]
    cells = [" / ".join(sorted({e["env"] for e in evals}))]
    tests = [u_test(e["returns"], base["returns"]) for e in evals[1:]]
    for i, e in enumerate(evals):
        text = f"{e['returns'].mean():.1f} ± {e['returns'].std():.1f}"
        significant = any(p < SIGNIFICANT for _, p in tests) if i == 0 else tests[i - 1][1] < SIGNIFICANT
        if i == best and len(set(means)) > 1:
            text = f"**{text}**" + (" †" if significant else "")
        cells.append(text)
    cells += [f"{p:.3g}" + (" †" if p < SIGNIFICANT else "") + f" (U={u:g})" for u, p in tests]
    lines = [
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
        "| " + " | ".join(cells) + " |",
        "",
        f"Bold: best mean. †: the distributions differ (two-sided Mann–Whitney U, p < {SIGNIFICANT}).",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    from . import aggregate

    p = ArgParser(
        prog="python -m es_ray.compare",
        description="Compare evaluations (paper Table 1 form), or "
        "algorithms over runs and games (IQM, probability of improvement).",
    )
    p.add_argument("files", nargs="*", help="evaluation JSON files from es_ray.evaluate")
    aggregate.add_arguments(p)
    args = p.parse_args(argv)
    try:
        if args.algorithm:
            if args.files:
                raise ConfigError(
                    "files", "given together with --algorithm", "either FILE... or --algorithm NAME FILE..."
                )
            suite = aggregate.suite_from_args(args)
            print(aggregate.report(suite, args.reps, args.reps_improvement, args.seed))
            return 0
        if len(args.files) < 2:
            raise ConfigError("files", f"{len(args.files)} given", "two or more evaluation files")
        evals = [load_eval(f) for f in args.files]
    except ConfigError as exc:
        return fail(exc)
    print(table(evals))
    return 0


if __name__ == "__main__":
    sys.exit(main())
