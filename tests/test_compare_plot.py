"""es-ray compare (Table 1 with Mann-Whitney U, rliable's aggregates) and es-ray plot."""

import json
from pathlib import Path

import numpy as np
import pytest

from es_ray.runtime.launch import run_training as train
from tests.helpers import quiet, small_cartpole

ROOT = Path(__file__).resolve().parents[1]
QUIET = dict(echo=quiet)


def cartpole(*sets):
    """The shared small run on 2 workers, its strategy the sets' optimizer.name (canonical if none)."""
    names = [s.split("=", 1)[1] for s in sets if s.startswith("optimizer.name=")]
    return small_cartpole(names[0] if names else "canonical", 2, 100, *sets)


def write_eval(path, returns):
    path.write_text(json.dumps({"env": "ALE/Pong-v5", "returns": list(returns)}))
    return str(path)


@pytest.mark.unit
def test_compare_prints_table_with_p_values(tmp_path, capsys):
    from scipy.stats import mannwhitneyu

    from es_ray.commands import compare

    rng = np.random.default_rng(0)
    a = rng.normal(10, 2, 30)
    b = rng.normal(14, 2, 30)
    c = rng.normal(10.1, 2, 30)
    files = [write_eval(tmp_path / f"{n}.json", x) for n, x in (("canonical", a), ("openai", b), ("other", c))]
    assert compare.main(files) == 0
    out = capsys.readouterr().out
    p_b = mannwhitneyu(b, a, alternative="two-sided").pvalue
    p_c = mannwhitneyu(c, a, alternative="two-sided").pvalue
    assert p_b < 0.05 < p_c
    assert f"{p_b:.3g} †" in out and f"{p_c:.3g} (" in out
    assert f"**{b.mean():.1f} ± {b.std():.1f}** †" in out
    assert "| env | canonical (n=30) | openai (n=30) | other (n=30) |" in out


@pytest.mark.unit
def test_compare_bad_input(tmp_path, capsys):
    from es_ray.commands import compare

    (tmp_path / "x.json").write_text("[]")
    assert compare.main([str(tmp_path / "x.json"), str(tmp_path / "x.json")]) == 2
    assert capsys.readouterr().err.startswith("error: ")


def write_suite(tmp_path):
    """3 runs of two algorithms on Pong and Qbert, and random play on each game."""
    rng = np.random.default_rng(1)
    files = {"a": [], "b": []}
    randoms = [
        write_eval_env(tmp_path / "random_pong.json", "ALE/Pong-v5", rng.normal(-20.5, 0.6, 30)),
        write_eval_env(tmp_path / "random_qbert.json", "ALE/Qbert-v5", rng.normal(160, 40, 30)),
    ]
    for k in range(3):
        for name, shift in (("a", 2.0), ("b", 0.0)):
            files[name].append(
                write_eval_env(
                    tmp_path / f"{name}_pong_{k}.json", "ALE/Pong-v5", rng.normal(-12 + 3 * k + shift, 2, 30)
                )
            )
            files[name].append(
                write_eval_env(
                    tmp_path / f"{name}_qbert_{k}.json", "ALE/Qbert-v5", rng.normal(600 + 200 * k + 300 * shift, 50, 30)
                )
            )
    return files, randoms


def suite_args(files, randoms):
    return ["--algorithm", "a", *files["a"], "--algorithm", "b", *files["b"], "--random", *randoms]


def write_eval_env(path, env, returns):
    path.write_text(json.dumps({"env": env, "returns": [float(x) for x in returns]}))
    return str(path)


@pytest.mark.unit
def test_compare_aggregates_runs_and_games_with_rliable(tmp_path, capsys):
    """IQM of human-normalised scores (random play from the --random files as 0) and the
    probability of improvement, against the definitions computed by hand."""
    import re

    from scipy.stats import trim_mean

    from es_ray.commands import compare

    files, randoms = write_suite(tmp_path)
    assert compare.main(suite_args(files, randoms) + ["--reps", "2000", "--reps-improvement", "200"]) == 0
    out = capsys.readouterr().out

    def scores(name):  # (runs, games), games in name order: Pong, Qbert
        low = {
            g: np.mean(json.loads((tmp_path / f"random_{g}.json").read_text())["returns"]) for g in ("pong", "qbert")
        }
        human = {"pong": 14.6, "qbert": 13455.0}
        return np.array(
            [
                [
                    (np.mean(json.loads((tmp_path / f"{name}_{g}_{k}.json").read_text())["returns"]) - low[g])
                    / (human[g] - low[g])
                    for g in ("pong", "qbert")
                ]
                for k in range(3)
            ]
        )

    a, b = scores("a"), scores("b")
    for name, m in (("a", a), ("b", b)):
        row = re.search(rf"^\| {name} \| (.*) \|$", out, re.M).group(1).split(" | ")
        point, lo, hi = map(float, re.match(r"(\S+) \[(\S+), (\S+)\]", row[1]).groups())  # the IQM column
        assert point == pytest.approx(trim_mean(m.ravel(), 0.25), abs=5e-4)
        assert lo <= point <= hi
        assert float(row[2].split()[0]) == pytest.approx(m.mean(), abs=5e-4)
    # P(a > b): per game, the share of run pairs where a's run beats b's, then the mean over games
    by_hand = np.mean([np.mean(a[:, g][:, None] > b[:, g][None, :]) for g in range(2)])
    point = float(re.search(r"^\| a over b \| (\S+) \|", out, re.M).group(1))
    assert point == pytest.approx(by_hand, abs=5e-4) and 0.5 < point < 1
    assert "| Pong | 1 |" in out and "| Qbert | 3 |" in out  # the paper's row-wise table too
    assert "Human-normalised scores ((score − random) / (human − random)) over 2 game(s)" in out
    # the peer comparison's reference is a reward threshold, and the report says so
    from es_ray.analysis import aggregate

    suite = aggregate.load_suite([["a", *files["a"]], ["b", *files["b"]]], randoms)
    text = aggregate.report(suite, 200, 100, seed=0, reference="threshold 3430")
    assert text.startswith("Normalised scores ((score − random) / (threshold 3430 − random)) over 2 game(s)")


@pytest.mark.unit
def test_compare_aggregate_bad_input(tmp_path, capsys):
    from es_ray.commands import compare

    files, randoms = write_suite(tmp_path)
    cases = [
        (["--algorithm", "a", *files["a"], "--algorithm", "b", *files["b"]], "--random: no random-play evaluation"),
        (
            ["--algorithm", "a", *files["a"], "--algorithm", "b", *files["b"][:-1], "--random", *randoms],
            "the same number of runs",
        ),
        (["--algorithm", "a", *files["a"], "--random", *randoms], "two or more --algorithm"),
    ]
    for args, needle in cases:
        assert compare.main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and needle in err[0], err


@pytest.mark.unit
def test_plot_interval_estimates_png(tmp_path):
    from es_ray.commands import plot

    files, randoms = write_suite(tmp_path)
    out = tmp_path / "intervals.png"
    assert plot.main(suite_args(files, randoms) + ["--reps", "500", "--out", str(out)]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_plot_writes_png(kept_actors, tmp_path):
    from es_ray.commands import plot

    run = tmp_path / "run"
    train(cartpole("stop.generations=3"), run, **QUIET, actors=kept_actors)
    assert plot.main([str(run), str(run), "--out", str(tmp_path / "curves.png")]) == 0
    data = (tmp_path / "curves.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
