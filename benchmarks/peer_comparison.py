"""es_ray's ARS and PGPE against EvoTorch's PGPE on a MuJoCo task: several seeds each, one run at a
time, every final policy evaluated on the same 10 episodes, reported with rliable (IQM with 95 %
stratified-bootstrap intervals, probability of improvement) through es_ray.analysis.aggregate.

    python benchmarks/peer_comparison.py --env HalfCheetah-v5 --budget 600 --seeds 5 --out peers/halfcheetah
    python benchmarks/peer_comparison.py --env Hopper-v5 --budget 600 --seeds 3 --systems ars,evotorch \
        --out peers/hopper
    python benchmarks/peer_comparison.py --report-only --env HalfCheetah-v5 --out peers/halfcheetah

Each run is a fresh process on a Ray of its own, with nothing else running (the machine's two
cores are the budget): es_ray ARS with configs/mujoco/<env>_ars.yaml (the ARS paper's
hyperparameters), es_ray PGPE with configs/mujoco/<env>.yaml, EvoTorch's PGPE (ClipUp, the
same hyperparameters as es_ray's PGPE config, a linear policy with observation normalisation,
2 Ray actors).

Every system trains on the same reward: the survival-bonus shift that the environment's ARS
config takes out of each step (`env.reward_shift`, 1 on Hopper) is given to es_ray's PGPE as
`env.reward_shift` and to EvoTorch as `GymNE(decrease_rewards_by=…)`; `--raw-reward` trains every
system on the environment's own reward instead. The report names the reward each run trained
on; the curves and the evaluation are on the environment's own rewards for all.

Runs are seeded 0 … seeds − 1; a finished run (its JSON exists) is not run again,
so an interrupted comparison goes on where it stopped. Every final policy then plays the same
10 evaluation episodes, reset with seeds 10,000 … 10,009, full 1,000-step cap, no exploration
noise; uniform random actions on the same seeds are the 0 of the normalised score, the ARS
paper's reward threshold for the task (its Table 1) the 1.

Writes, under --out: one JSON per run (<system>_s<seed>.json: evaluation returns, the learning
curve, environment steps to the paper's threshold), random.json, report.md (the rliable tables)
and curves.png (median and interquartile band of the training return against environment steps
and against wall-clock time).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SYSTEMS = ("ars", "pgpe", "evotorch")
LABELS = {"ars": "es_ray ARS", "pgpe": "es_ray PGPE", "evotorch": "EvoTorch PGPE"}
EVAL_SEEDS = range(10_000, 10_010)
# Mania, Guy & Recht 2018, Table 1: the reward thresholds their episode counts are measured to.
THRESHOLDS = {"Hopper": 3120, "HalfCheetah": 3430, "Walker2d": 4390, "Ant": 3580, "Humanoid": 6000}


def task(env_id: str) -> str:
    return env_id.split("-v")[0]


def config_path(env_id: str, system: str) -> Path:
    name = task(env_id).lower()
    return ROOT / "configs" / "mujoco" / (f"{name}_ars.yaml" if system == "ars" else f"{name}.yaml")


def training_shift(env_id: str) -> float:
    """The reward shift the environment's ARS config trains on (its survival bonus per step)."""
    from es_ray.config import load_config

    return float(load_config(config_path(env_id, "ars")).env.reward_shift)


def reward_name(shift: float) -> str:
    return "the environment's own reward" if not shift else f"the reward less {shift:g} a step (ARS's shift)"


def play(env_id: str, act, seeds) -> list[float]:
    """Returns of `act` (observation → action) on `env_id` reset with each seed."""
    import gymnasium as gym

    env, returns = gym.make(env_id), []
    for seed in seeds:
        obs, _ = env.reset(seed=int(seed))
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(act(obs))
            total, done = total + float(reward), terminated or truncated
        returns.append(total)
    env.close()
    return returns


def steps_to(curve: list[dict], threshold: float, key: str = "steps") -> int | None:
    """Environment steps (or `key`: episodes, where the curve counts them) when the population's
    mean training return first reached `threshold`."""
    return next((row.get(key) for row in curve if row["train_mean"] >= threshold), None)


# ---------------------------------------------------------------------------- es_ray runs
def es_ray_command(env_id: str, system: str, seed: int, budget: float, run_dir: Path, shift: float) -> list[str]:
    """`python -m es_ray.run` for one run, training on the reward less `shift` a step."""
    sets = [f"seed={seed}", f"stop.time_s={budget}", "stop.generations=null", f"env.id={env_id}"]
    sets.append(f"env.reward_shift={shift:g}")
    command = [sys.executable, "-m", "es_ray.run", "--config", str(config_path(env_id, system)), "--out", str(run_dir)]
    return command + [a for s in sets for a in ("--set", s)]


def run_es_ray(env_id: str, system: str, seed: int, budget: float, out: Path, shift: float) -> dict:
    import es_ray

    run_dir = out / f"{system}_s{seed}_run"
    command = es_ray_command(env_id, system, seed, budget, run_dir, shift)
    print(" ".join(command), flush=True)
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, cwd=ROOT)
    policy = es_ray.load_policy(run_dir)  # greedy: no action noise outside training
    returns = play(env_id, policy.act, EVAL_SEEDS)
    return {"command": " ".join(command), "curve": es_ray_curve(run_dir), "eval_returns": returns}


def es_ray_curve(run_dir: Path) -> list[dict]:
    """Each generation's environment steps, time and population mean training return, on the
    environment's own rewards: a run with env.reward_shift s (ARS's survival-bonus shift) took s
    per step out of each training episode, added back here with the generation's mean episode
    length (its steps over its episodes; these runs play no evaluation episodes)."""
    import yaml

    shift = float(yaml.safe_load((run_dir / "config.yaml").read_text())["env"].get("reward_shift") or 0.0)
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    curve, before, episodes = [], 0, 0
    for r in rows:
        length, episodes = (r["frames"] - before) / r["episodes"], episodes + r["episodes"]
        mean = r["train_mean"] + shift * length
        curve.append({"steps": r["frames"], "episodes": episodes, "time_s": r["time_s"], "train_mean": mean})
        before = r["frames"]
    return curve


# ---------------------------------------------------------------------------- EvoTorch runs
def run_evotorch(env_id: str, seed: int, budget: float, out: Path, shift: float) -> dict:
    """In a process of its own (EvoTorch starts its own Ray)."""
    args = [
        sys.executable,
        __file__,
        "--evotorch-run",
        env_id,
        str(budget),
        str(seed),
        str(out / f"evotorch_s{seed}_run.json"),
        repr(shift),
    ]
    print(" ".join(args), flush=True)
    subprocess.run(args, check=True, cwd=ROOT)
    return json.loads((out / f"evotorch_s{seed}_run.json").read_text())


def evotorch_problem(env_id: str, shift: float, num_actors: int | None = 2):
    """EvoTorch's problem for `env_id`: a linear policy with observation normalisation, trained
    on the reward less `shift` a step (EvoTorch's `decrease_rewards_by`)."""
    from evotorch.neuroevolution import GymNE

    return GymNE(
        env=env_id,
        network="Linear(obs_length, act_length)",
        observation_normalization=True,
        num_actors=num_actors,
        decrease_rewards_by=shift,
    )


def evotorch_child(env_id: str, budget: float, seed: int, out: str, shift: float) -> None:
    import logging

    import ray
    import torch
    from evotorch.algorithms import PGPE

    from es_ray.config import load_config

    p = load_config(config_path(env_id, "pgpe")).optimizer.params  # the same hyperparameters as es_ray's PGPE
    # A Ray of its own on this machine's 2 CPUs: EvoTorch's own ray.init() would join whatever Ray
    # /tmp/ray/ray_current_cluster names, which may be long gone (it then waits for it forever).
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level=logging.WARNING)
    torch.manual_seed(seed)
    problem = evotorch_problem(env_id, shift)
    searcher = PGPE(
        problem,
        popsize=p.lam,
        center_learning_rate=p.lr,
        stdev_learning_rate=p.lr_sigma,
        stdev_max_change=p.sigma_max_change,
        optimizer="clipup",
        optimizer_config={"max_speed": p.max_speed, "momentum": p.momentum},
        radius_init=p.radius_init,
    )
    t0, curve, steps_before, episodes_before = time.time(), [], 0, 0
    while time.time() - t0 < budget:
        searcher.step()
        steps = int(searcher.status.get("total_interaction_count", 0))
        episodes = int(searcher.status.get("total_episode_count", 0))
        # mean_eval is on the reward it trained on; the curve, as es_ray's, on the environment's own
        length = (steps - steps_before) / max(episodes - episodes_before, 1)
        mean = float(searcher.status["mean_eval"]) + shift * length
        curve.append({"steps": steps, "episodes": episodes, "time_s": time.time() - t0, "train_mean": mean})
        steps_before, episodes_before = steps, episodes
    policy = problem.to_policy(searcher.status["center"])  # with its observation normaliser

    def act(obs):
        with torch.no_grad():
            return policy(torch.as_tensor(obs, dtype=torch.float32)).numpy()

    result = {
        "command": f"EvoTorch PGPE, torch seed {seed}",
        "curve": curve,
        "eval_returns": play(env_id, act, EVAL_SEEDS),
    }
    problem.kill_actors()
    ray.shutdown()
    Path(out).write_text(json.dumps(result))


# ---------------------------------------------------------------------------- the report
def write_evaluation(path: Path, env_id: str, returns: list[float], source: str) -> None:
    """In es_ray.evaluate's format, for es_ray.analysis.aggregate."""
    path.write_text(json.dumps({"source": source, "env": env_id, "returns": returns, "mean": float(np.mean(returns))}))


def report(env_id: str, out: Path, systems: list[str], reps: int) -> str:
    from es_ray.analysis import aggregate

    runs = {s: sorted(out.glob(f"{s}_s*.json"), key=lambda p: p.name) for s in systems}
    runs = {s: [p for p in paths if not p.name.endswith("_run.json")] for s, paths in runs.items()}
    threshold = THRESHOLDS[task(env_id)]
    for system, paths in runs.items():  # es_ray's curves read again from the run directories, if kept
        for path in paths if system != "evotorch" else ():
            run_dir, result = out / f"{path.stem}_run", json.loads(path.read_text())
            if (run_dir / "metrics.jsonl").exists():
                result["curve"] = es_ray_curve(run_dir)
                result["steps_to_threshold"] = steps_to(result["curve"], threshold)
                path.write_text(json.dumps(result, indent=1))
    groups = []
    for system, paths in runs.items():
        files = []
        for path in paths:
            result = json.loads(path.read_text())
            evaluation = out / "evaluations" / path.name
            evaluation.parent.mkdir(exist_ok=True)
            write_evaluation(evaluation, env_id, result["eval_returns"], f"{system} {path.stem}")
            files.append(str(evaluation))
        if files:
            groups.append([LABELS[system], *files])
    suite = aggregate.load_suite(groups, [str(out / "random.json")], [f"{env_id}={threshold}"])
    lines = [
        f"# {env_id}: {', '.join(f'{LABELS[s]} × {len(p)}' for s, p in runs.items())}",
        "",
        f"Scores normalised as (return − random) / ({threshold} − random): uniform random actions 0, "
        f"the ARS paper's threshold for {task(env_id)} 1; each run's score is the mean of its 10 evaluation episodes.",
        "",
        aggregate.report(suite, reps, max(1000, reps // 10), seed=0, reference=f"threshold {threshold}"),
        "",
        "Training reward of each system's runs (evaluation: the environment's own reward, for all):",
        "",
        *[f"- {LABELS[s]}: {trained_on(out, p)}" for s, p in runs.items() if p],
        "",
        f"Environment steps until the population's mean training return first reached {threshold}:",
        "",
    ]
    for system, paths in runs.items():
        reached = []
        for path in paths:
            curve = json.loads(path.read_text())["curve"]
            steps, episodes = steps_to(curve, threshold), steps_to(curve, threshold, "episodes")
            reached.append(
                "not reached" if steps is None else f"{steps:,}" + (f" ({episodes:,} episodes)" if episodes else "")
            )
        lines.append(f"- {LABELS[system]}: " + ", ".join(reached))
    plot_curves(out, runs)
    return "\n".join(lines)


def trained_on(out: Path, paths: list[Path]) -> str:
    """The reward these runs trained on, from each run's own record (a run without one: the
    comparison's older form, where only ARS's config took a shift)."""
    names = []
    for path in paths:
        result = json.loads(path.read_text())
        shift = result.get("train_reward_shift")
        if shift is None:  # recorded before every system got the same shift: es_ray's config says
            run_dir = out / f"{path.stem}_run"
            if (run_dir / "config.yaml").exists():
                import yaml

                shift = float(yaml.safe_load((run_dir / "config.yaml").read_text())["env"].get("reward_shift") or 0.0)
        names.append("unknown (not recorded)" if shift is None else reward_name(shift))
    return ", ".join(sorted(set(names)))


def plot_curves(out: Path, runs: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for system, paths in runs.items():
        curves = [json.loads(p.read_text())["curve"] for p in paths]
        curves = [c for c in curves if c]
        if not curves:
            continue
        for ax, key, label in ((axes[0], "steps", "environment steps"), (axes[1], "time_s", "wall-clock time (s)")):
            end = min(c[-1][key] for c in curves)
            grid = np.linspace(0, end, 200)
            ys = np.array([np.interp(grid, [r[key] for r in c], [r["train_mean"] for r in c]) for c in curves])
            q1, median, q3 = np.percentile(ys, [25, 50, 75], axis=0)
            ax.plot(grid, median, label=f"{LABELS[system]} ({len(curves)} runs)")
            ax.fill_between(grid, q1, q3, alpha=0.25)
            ax.set_xlabel(label)
    axes[0].set_ylabel("population mean training return")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=120)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--evotorch-run"]:
        env_id, budget, seed, out, shift = argv[1:6]
        evotorch_child(env_id, float(budget), int(seed), out, float(shift))
        return 0
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", required=True, choices=[f"{t}-v5" for t in THRESHOLDS])
    p.add_argument("--budget", type=float, default=600.0, help="wall-clock seconds per run")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--systems", default=",".join(SYSTEMS), help=f"comma-separated, of {', '.join(SYSTEMS)}")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--reps", type=int, default=50_000, help="bootstrap replications")
    p.add_argument("--report-only", action="store_true", help="report the runs already under --out")
    p.add_argument(
        "--raw-reward",
        action="store_true",
        help="train every system on the environment's own reward (default: on the ARS config's shift, all alike)",
    )
    args = p.parse_args(argv)
    systems = [s for s in args.systems.split(",") if s]
    unknown = [s for s in systems if s not in SYSTEMS]
    if unknown:
        print(f"error: --systems: unknown {', '.join(unknown)} (allowed: {', '.join(SYSTEMS)})", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    threshold = THRESHOLDS[task(args.env)]
    shift = 0.0 if args.raw_reward else training_shift(args.env)
    if not args.report_only:
        random_file = args.out / "random.json"
        if not random_file.exists():
            import gymnasium as gym

            space = gym.make(args.env).action_space
            space.seed(0)
            write_evaluation(random_file, args.env, play(args.env, lambda obs: space.sample(), EVAL_SEEDS), "random")
        for seed in range(args.seeds):
            for system in systems:
                path = args.out / f"{system}_s{seed}.json"
                if path.exists():
                    continue
                t0 = time.time()
                if system == "evotorch":
                    result = run_evotorch(args.env, seed, args.budget, args.out, shift)
                else:
                    result = run_es_ray(args.env, system, seed, args.budget, args.out, shift)
                result.update(system=system, seed=seed, env=args.env, budget_s=args.budget, wall_s=time.time() - t0)
                result["train_reward_shift"] = shift
                result["steps_to_threshold"] = steps_to(result["curve"], threshold)
                path.write_text(json.dumps(result, indent=1))
                mean = np.mean(result["eval_returns"])
                print(
                    f"{LABELS[system]} seed {seed}: evaluation mean {mean:.1f} ({time.time() - t0:.0f} s)", flush=True
                )
    text = report(args.env, args.out, systems, args.reps)
    (args.out / "report.md").write_text(text + "\n")
    print(text)
    print(f"wrote {args.out / 'report.md'} and {args.out / 'curves.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
