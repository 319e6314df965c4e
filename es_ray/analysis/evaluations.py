"""Evaluation files (JSON of `es_ray.evaluate`) and the paper's Table 1: mean ± std of each
evaluation, the best mean in bold, and the two-sided Mann–Whitney U test of each against the
first (scipy.stats.mannwhitneyu)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.stats import mannwhitneyu

from es_ray.config import ConfigError

SIGNIFICANT = 0.05


def load_eval(path: str) -> dict:
    """An evaluation file, local or at a URI (es_ray.runs.storage)."""
    from es_ray.runs.storage import is_uri, read_text

    p = Path(path.split("://", 1)[1]) if is_uri(path) else Path(path)
    try:
        data = json.loads(read_text(path, path))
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
