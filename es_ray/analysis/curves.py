"""Training curves like the paper's Fig. 4: evaluation return and train mean against training
frames and against wall-clock time, one line per run, read from each run's metrics.jsonl."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from es_ray.config import ConfigError
from es_ray.runs.rundir import RunDir


def smooth(y: np.ndarray, window: int) -> np.ndarray:
    """Moving average over the last `window` generations, of the finite values among them (a
    generation without an eval_return is left out, not counted as 0); NaN where none is."""
    if window <= 1 or len(y) < window:
        return y
    finite = np.isfinite(y)
    kernel = np.ones(window)
    sums = np.convolve(np.where(finite, y, 0.0), kernel, mode="valid")
    counts = np.convolve(finite.astype(float), kernel, mode="valid")
    valid = np.full(sums.shape, np.nan)
    np.divide(sums, counts, out=valid, where=counts > 0)
    return np.concatenate([y[: window - 1], valid])


def plot(runs: list[Path], out: Path, window: int = 1) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharey="row")
    for run in runs:
        rows = RunDir(run).read_metrics()
        if not rows:
            raise ConfigError(str(run), "has no metrics.jsonl rows", "a run directory of es_ray.run")
        frames = np.array([r["frames"] for r in rows], dtype=float)
        hours = np.array([r["time_s"] for r in rows], dtype=float) / 3600
        for row, key in enumerate(("eval_return", "train_mean")):
            y = np.array([np.nan if r.get(key) is None else r[key] for r in rows], dtype=float)
            for col, x in enumerate((frames, hours)):
                axes[row, col].plot(x, smooth(y, window), label=run.name)
    for row, key in enumerate(("evaluation return (θ_t)", "train mean return")):
        axes[row, 0].set_ylabel(key)
    for col, label in enumerate(("training frames", "wall-clock hours")):
        axes[1, col].set_xlabel(label)
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
