"""ES against GRPO on Countdown (benchmarks/es_vs_grpo.py), end to end in a few steps: the
Countdown model is made here (benchmarks/countdown_model.py, its solver checked), each arm trains
it for a few seconds, and both leave run directories that es_ray's readers take unchanged:
metrics.jsonl rows with the same fields (`es-ray plot`), an evaluation file (`es-ray compare`)
and the held-out curve of both on the same problems."""

import importlib.util
import json
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _script(name: str):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.unit
def test_the_solver_finds_an_expression_every_countdown_problem_has():
    """Every problem es_ray's Countdown makes has an answer (its target is an expression of its
    numbers); the solver finds one, and Countdown's reward says it is right."""
    from es_ray.envs.text_tasks import Countdown

    cm = _script("countdown_model")
    task = Countdown(**cm.TASK)
    rng = np.random.default_rng(3)
    for _ in range(300):
        p = task.problem(rng)
        answer = cm.solve(p.numbers, p.target)
        assert answer is not None and task.reward(p, answer) == 1.0, (p, answer)
    assert cm.solve((2, 3, 4), 24) == "2*(3*4)"
    assert cm.solve((1, 1, 1), 29) is None
    assert eval(cm.solve((7, 3, 2), Fraction(7, 5)) or "0") == 1.4  # exact division found


@pytest.mark.slow
def test_both_arms_leave_run_directories_es_ray_reads(no_ray, tmp_path):
    from es_ray.analysis.curves import plot
    from es_ray.analysis.evaluations import load_eval

    cm = _script("countdown_model")
    arms = _script("es_vs_grpo")
    model, facts = cm.made(tmp_path / "cache", steps=30)
    assert (model / "config.json").is_file() and 0.0 <= facts["held_out_accuracy"] <= 1.0
    again, same = cm.made(tmp_path / "cache", steps=30)  # cached by the settings' hash
    assert again == model and same["made_at"] == facts["made_at"]

    runs = {}
    for arm in ("es", "grpo"):
        run = tmp_path / f"{arm}_s0"
        if arm == "es":
            spent = arms.es_arm(model, 0, 25.0, run, {"checkpoint.every": 1, "optimizer.lam": 4, "llm.problems": 2})
        else:
            spent = arms.grpo_arm(model, 0, 12.0, run, None, save_s=4.0)
        assert spent["wall_s"] > 0 and spent["cpu_s"] > 0
        curve = arms.held_out_curve(arm, run, model, spent["cpu_s"] / spent["wall_s"])
        assert len(curve) >= 2 and curve[0]["time_s"] == 0.0  # the model before training, then each save
        assert curve[0]["accuracy"] == pytest.approx(facts["held_out_accuracy"])  # the same problems, the same greedy
        runs[arm] = run
    fields = {"generation", "frames", "episodes", "time_s", "train_mean", "train_max", "train_min", "eval_return"}
    for arm, run in runs.items():
        rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
        assert rows and all(fields <= set(r) for r in rows), arm
        pairs = zip(rows, rows[1:], strict=False)
        assert all(a["frames"] <= b["frames"] and a["time_s"] <= b["time_s"] for a, b in pairs)
        ev = load_eval(str(run / "evaluation.json"))
        assert ev["env"] == "countdown" and len(ev["returns"]) == cm.HELD_OUT
        assert set(np.unique(ev["returns"])) <= {0.0, 1.0}
    png = plot([runs["es"], runs["grpo"]], tmp_path / "curves.png")
    assert png.stat().st_size > 0
