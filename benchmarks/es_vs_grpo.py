"""ES (es_ray) against GRPO (TRL's GRPOTrainer) on Countdown: the same pretrained model, reward,
held-out problems, evaluation and time on the machine.

    python benchmarks/es_vs_grpo.py --seeds 5 --budget-s 300 --out DIR [--arms es grpo]
                                    [--grpo-lr 1e-5 3e-5 1e-4] [--es-set KEY=VALUE ...]

The model is benchmarks/countdown_model.py's (made once, cached). Each (arm, seed) runs alone
on the machine for `--budget-s` seconds of wall time, the arms in turns; its machine CPU-seconds
(from /proc/stat) are recorded beside. The arms:

- **es**: `es_ray.train` on configs/llm/countdown_small.yaml (Qiu et al.'s N = 30, σ = 0.001,
  α = 5e-4, plain gradient, full rank, counter noise, 2 workers), a checkpoint every 5
  generations, stopped by `stop.time_s`;
- **grpo**: `trl.GRPOTrainer` with its defaults but for what a CPU run of this size needs
  (named in GRPO_ARGS), on prompts of the same Countdown drawn from the seed, the reward
  es_ray's own (es_ray.envs.text_tasks.Countdown.reward, imported), a save every `--save-s`
  seconds; its log written as an es_ray run directory (metrics.jsonl with es_ray's fields:
  generation = optimizer step, frames = completion tokens so far, episodes = completions in the
  step, time_s, train_mean/max/min = the step's rewards).

Every saved model of both arms is then scored on the same HELD_OUT problems (countdown_model's
held-out seed), greedy, by es_ray.policies.causal_lm.greedy_completions: accuracy against
wall seconds, machine CPU-seconds and completions generated goes into each run's heldout.jsonl,
the final one into <run>/evaluation.json (per-problem 1/0, `env: countdown`), which
`es-ray compare --algorithm es ... --algorithm grpo ...` reads (IQM, 95 % bootstrap intervals,
probability of improvement, through rliable). A summary is printed and written to
DIR/summary.json.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import countdown_model  # noqa: E402  (a script of benchmarks/, found by the path above)

CONFIG = ROOT / "configs" / "llm" / "countdown_small.yaml"
GRPO_ARGS = {  # what differs from GRPOConfig's defaults, and why
    "per_device_train_batch_size": 8,  # one prompt's group a step: 8 completions (the default group size)
    "num_generations": 8,
    "max_completion_length": countdown_model.MAX_NEW_TOKENS,  # the ES arm's llm.max_new_tokens
    "use_cpu": True,
    "report_to": "none",
    "save_strategy": "no",  # saved by time instead (SaveByTime), like the ES arm's checkpoints
    "logging_steps": 1,
    "max_steps": 1_000_000,  # the time budget stops it
}


def machine_cpu_s() -> float:
    """CPU-seconds the machine has spent (all cores, user + system + nice), from /proc/stat."""
    import os

    with open("/proc/stat") as f:
        user, nice, system = (int(x) for x in f.readline().split()[1:4])
    return (user + nice + system) / os.sysconf("SC_CLK_TCK")


def held_out_problems():
    from es_ray.envs.text_tasks import Countdown

    task = Countdown(**countdown_model.TASK)
    rng = np.random.default_rng(countdown_model.HELD_OUT_SEED)
    return task, [task.problem(rng) for _ in range(countdown_model.HELD_OUT)]


def score(model, tokenizer, task, problems) -> list[float]:
    """1.0 for each held-out problem whose greedy completion is a correct expression, else 0."""
    from es_ray.policies.causal_lm import greedy_completions

    done = greedy_completions(model, tokenizer, [p.prompt for p in problems], countdown_model.MAX_NEW_TOKENS)
    return [float(task.reward(p, text) == 1.0) for p, (text, _) in zip(problems, done, strict=True)]


# ---------------------------------------------------------------------------- the ES arm
def es_arm(model: Path, seed: int, budget_s: float, out: Path, sets: dict) -> dict:
    import ray

    from es_ray.api import train

    overrides = {
        "llm.model": str(model),
        "seed": seed,
        "stop.time_s": budget_s,
        "stop.generations": None,
        "checkpoint.every": 5,
        "checkpoint.keep": None,
        "eval.episodes": 0,  # the held-out evaluation below is both arms' one
        **sets,
    }
    c0, t0 = machine_cpu_s(), time.time()
    try:
        train(config=CONFIG, out=out, overrides=overrides, echo=lambda *_: None)
    finally:
        ray.shutdown()
    return {"wall_s": time.time() - t0, "cpu_s": machine_cpu_s() - c0}


def es_points(run: Path) -> list[dict]:
    """(time_s, completions, θ) of each checkpoint of an ES run, oldest first."""
    from es_ray.runs import checkpoint as ckpt

    points = []
    for path in ckpt.list_checkpoints(run):
        c = ckpt.load(path)  # an episode is llm.problems completions
        completions = c.episodes * c.config.llm.problems
        points.append({"time_s": c.time_s, "completions": completions, "theta": c.theta, "step": c.generation})
    return points


# ---------------------------------------------------------------------------- the GRPO arm
def grpo_arm(model: Path, seed: int, budget_s: float, out: Path, lr: float | None, save_s: float) -> dict:
    import torch
    from datasets import Dataset
    from transformers import AutoTokenizer, TrainerCallback
    from trl import GRPOConfig, GRPOTrainer

    from es_ray.envs.text_tasks import Countdown, Problem

    task = Countdown(**countdown_model.TASK)
    rng = np.random.default_rng(seed)
    prompts = [task.problem(rng) for _ in range(20_000)]
    data = Dataset.from_list([{"prompt": p.prompt, "numbers": list(p.numbers), "target": p.target} for p in prompts])

    def countdown_reward(prompts, completions, numbers, target, **_):  # es_ray's reward, not a copy
        rows = zip(prompts, completions, numbers, target, strict=True)
        return [task.reward(Problem(pr, tuple(n), t), c) for pr, c, n, t in rows]

    out.mkdir(parents=True, exist_ok=True)
    log = (out / "metrics.jsonl").open("w")
    t0, state = time.time(), {"frames": 0, "last_save": 0.0}

    class RunDirectory(TrainerCallback):
        """Each step's log as an es_ray metrics row; a save every `save_s` s; the budget."""

        def on_log(self, args, st, control, logs=None, **kwargs):
            if not logs or "reward" not in logs:
                return
            n = GRPO_ARGS["per_device_train_batch_size"]
            state["frames"] += int(round(logs.get("completions/mean_length", 0.0) * n))
            mean, std = logs["reward"], logs.get("reward_std", 0.0)
            row = {
                "generation": st.global_step - 1,
                "frames": state["frames"],
                "episodes": n,
                "time_s": round(time.time() - t0, 3),
                "train_mean": mean,
                "train_max": mean + std,  # TRL logs the mean and spread of a step's rewards, not their range
                "train_min": mean - std,
                "eval_return": None,
                "learning_rate": logs.get("learning_rate"),
            }
            log.write(json.dumps(row) + "\n")
            log.flush()

        def on_step_end(self, args, st, control, model=None, **kwargs):
            now = time.time() - t0
            if now - state["last_save"] >= save_s or now >= budget_s:
                state["last_save"] = now
                saved = out / "checkpoints" / f"step_{st.global_step:06d}"
                trainer.model.save_pretrained(saved)
                completions = st.global_step * GRPO_ARGS["per_device_train_batch_size"]
                (saved / "state.json").write_text(json.dumps({"time_s": now, "completions": completions}))
            if now >= budget_s:
                control.should_training_stop = True

    torch.manual_seed(seed)
    args = GRPOConfig(output_dir=str(out / "trl"), seed=seed, **GRPO_ARGS, **({"learning_rate": lr} if lr else {}))
    tokenizer = AutoTokenizer.from_pretrained(model)
    c0 = machine_cpu_s()
    trainer = GRPOTrainer(
        model=str(model),
        reward_funcs=[countdown_reward],
        args=args,
        train_dataset=data,
        processing_class=tokenizer,
        callbacks=[RunDirectory()],
    )
    trainer.train()
    log.close()
    shutil.rmtree(out / "trl", ignore_errors=True)
    tokenizer.save_pretrained(out / "tokenizer")
    return {"wall_s": time.time() - t0, "cpu_s": machine_cpu_s() - c0, "learning_rate": args.learning_rate}


# ---------------------------------------------------------------------------- scoring
def held_out_curve(arm: str, run: Path, model: Path, cpu_per_wall: float) -> list[dict]:
    """Held-out accuracy of every saved model of the run, with its time, machine CPU-seconds
    (the run's CPU share times its time) and completions; the last also as evaluation.json."""
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from es_ray.config import load_config
    from es_ray.policies.causal_lm import CausalLM

    task, problems = held_out_problems()
    tokenizer = AutoTokenizer.from_pretrained(model)
    curve, returns = [], []
    start = CausalLM(load_config(None, [f"llm.model={model}"]).llm)
    base = score(start.model, start.tokenizer, task, problems)
    curve.append({"time_s": 0.0, "cpu_s": 0.0, "completions": 0, "accuracy": float(np.mean(base))})
    if arm == "es":
        for p in es_points(run):
            start.buffer[:] = p["theta"]
            returns = score(start.model, start.tokenizer, task, problems)
            curve.append(_point(p["time_s"], cpu_per_wall, p["completions"], returns))
    else:
        for saved in sorted((run / "checkpoints").glob("step_*")):
            facts = json.loads((saved / "state.json").read_text())
            returns = score(AutoModelForCausalLM.from_pretrained(saved).eval(), tokenizer, task, problems)
            curve.append(_point(facts["time_s"], cpu_per_wall, facts["completions"], returns))
    (run / "heldout.jsonl").write_text("".join(json.dumps(c) + "\n" for c in curve))
    final = returns or base
    (run / "evaluation.json").write_text(json.dumps({"env": "countdown", "returns": final}) + "\n")
    return curve


def _point(time_s: float, cpu_per_wall: float, completions: int, returns: list[float]) -> dict:
    return {
        "time_s": time_s,
        "cpu_s": time_s * cpu_per_wall,
        "completions": completions,
        "accuracy": float(np.mean(returns)),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--budget-s", type=float, default=300.0)
    p.add_argument("--arms", nargs="+", default=["es", "grpo"], choices=["es", "grpo"])
    p.add_argument("--grpo-lr", type=float, nargs="+", default=[None], help="GRPO learning rates (default: TRL's)")
    p.add_argument("--es-set", nargs="*", default=[], help="KEY=VALUE overrides of the ES arm's config")
    p.add_argument("--save-s", type=float, default=30.0, help="GRPO: seconds between saved models")
    p.add_argument("--cache", type=Path, default=countdown_model.DEFAULT_CACHE)
    args = p.parse_args(argv)
    import yaml

    sets = {k: yaml.safe_load(v) for k, v in (s.split("=", 1) for s in args.es_set)}
    model, facts = countdown_model.made(args.cache)
    print(f"model {model}: {facts['parameters']:,} parameters, held-out accuracy {facts['held_out_accuracy']:.3f}")
    arms = [("es", None)] if "es" in args.arms else []
    arms += [("grpo", lr) for lr in args.grpo_lr] if "grpo" in args.arms else []
    summary = []
    for seed in range(args.seeds):
        for arm, lr in arms if seed % 2 == 0 else arms[::-1]:  # in turns: drift hits every arm
            name = arm if lr is None else f"{arm}_lr{lr:g}"
            run = args.out / f"{name}_s{seed}"
            if run.exists():
                shutil.rmtree(run)
            if arm == "es":
                spent = es_arm(model, seed, args.budget_s, run, sets)
            else:
                spent = grpo_arm(model, seed, args.budget_s, run, lr, args.save_s)
            curve = held_out_curve(arm, run, model, spent["cpu_s"] / spent["wall_s"])
            row = {"arm": name, "seed": seed, **spent, "final_accuracy": curve[-1]["accuracy"], "curve": curve}
            summary.append(row)
            print(json.dumps({k: v for k, v in row.items() if k != "curve"}), flush=True)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
