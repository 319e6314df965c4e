"""Part l, language models at inference speed: ES tokens/s of whole generations against one plain
batched `generate` of as many prompts and tokens, on the same CPUs.

For each model size (GPT-2 shapes with random weights, made here with save_pretrained: about
25M parameters, and GPT-2 small's 124M) and each way of playing a candidate:

- **plain**: this process, every core's thread, one `generate` of λ · P prompts of the task (the
  problems of seeds 0 … λ − 1), greedy, `max_new_tokens` each: the tokens over its wall;
- **full rank**: `es_ray.train`, 2 workers, λ candidates, each θ + σε written into the model and
  its P problems completed in one batched `generate` (`workers.lockstep: 1`), with noise from
  counters, and again with the shared table (`noise.source: table`: ε is read, not made);
- **full-rank ceiling**: no ES, one process per core (a thread each, as a worker has), each
  completing P problems in one `generate` over a model of its own, all at once: what full
  rank reaches with perturbation free, since every candidate's own weights stream through
  memory once per token for only P sequences;
- **low-rank lockstep**: the same with `optimizer.noise: lowrank` (r = 1) and
  `workers.lockstep: K`: K candidates' K · P sequences in one `generate` over θ_t.

A generation's tokens/s is its tokens (the row's frames) over its wall (the rows' time_s), the
median of the measured generations after the first; every figure includes the perturbation,
the generation and the scoring. Each worker's peak PSS is sampled as it runs, once a second
(es_ray.bench.worker_memory: a sampler takes CPU from what it samples). Plain is measured
before, between and after the ES runs, and its figure is the median of those walls.

    python -m es_ray.bench --parts l
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from es_ray.bench.worker_memory import MIB, PeakPSS, worker_pids

TASK = {
    "count": 3,
    "low": 1,
    "high": 9,
    "template": "{numbers}->{target}:",
}  # a short prompt: the tokens are generated ones
SIZES = {  # GPT-2 shapes: (n_embd, n_layer, n_head, vocab_size)
    "25M": (512, 8, 8, None),
    "124M": (768, 12, 12, 50_257),
}


def make_model(path: Path, size: str) -> Path:
    from es_ray.policies.causal_lm import make_random_model

    n_embd, n_layer, n_head, vocab = SIZES[size]
    return make_random_model(path, seed=0, n_embd=n_embd, n_layer=n_layer, n_head=n_head, vocab_size=vocab)


def plain(model: Path, prompts: int, max_new_tokens: int, threads: int, repeats: int = 3) -> dict:
    """One batched `generate` of `prompts` task prompts in this process, `repeats` times after a
    warm-up of one prompt: the tokens and each wall."""
    import numpy as np
    import torch

    from es_ray.config import load_config
    from es_ray.envs.text_tasks import Countdown
    from es_ray.policies.causal_lm import CausalLM

    lm = CausalLM(load_config(None, [f"llm.model={model}"]).llm)
    torch.set_num_threads(threads)  # CausalLM sets one, as a worker has
    task = Countdown(**TASK)
    texts = [task.problem(np.random.default_rng(i)).prompt for i in range(prompts)]
    lm.complete(texts[:1], 2)
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        done = lm.complete(texts, max_new_tokens)
        walls.append(time.perf_counter() - t0)
    return {"tokens": sum(n for _, n in done), "walls_s": walls}


def _ceiling_worker(model: str, prompts: int, max_new_tokens: int, repeats: int, start, results) -> None:
    import numpy as np
    import torch

    from es_ray.config import load_config
    from es_ray.envs.text_tasks import Countdown
    from es_ray.policies.causal_lm import CausalLM

    lm = CausalLM(load_config(None, [f"llm.model={model}"]).llm)
    torch.set_num_threads(1)
    task = Countdown(**TASK)
    texts = [task.problem(np.random.default_rng(i)).prompt for i in range(prompts)]
    lm.complete(texts, 2)
    start.wait()  # every process loaded and warm: they generate at once, sharing memory bandwidth
    walls, tokens = [], 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        done = lm.complete(texts, max_new_tokens)
        walls.append(time.perf_counter() - t0)
        tokens = sum(n for _, n in done)
    results.put((tokens, walls))


def full_rank_ceiling(model: Path, problems: int, max_new_tokens: int, cores: int, repeats: int = 5) -> dict:
    """`cores` processes, one thread each, each completing `problems` prompts in one `generate`
    `repeats` times, all at once: the tokens/s of all of them (each one's tokens over the median
    of its walls, summed)."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    start, results = ctx.Barrier(cores), ctx.Queue()
    procs = [
        ctx.Process(target=_ceiling_worker, args=(str(model), problems, max_new_tokens, repeats, start, results))
        for _ in range(cores)
    ]
    for proc in procs:
        proc.start()
    try:
        got = [results.get(timeout=900) for _ in procs]
    finally:
        for proc in procs:
            proc.join(timeout=60)
            if proc.is_alive():
                proc.kill()
    return {
        "processes": cores,
        "walls_s": [w for _, walls in got for w in walls],
        "tokens_per_s": sum(tokens / statistics.median(walls) for tokens, walls in got),
    }


def es(
    model: Path,
    out: Path,
    lam: int,
    problems: int,
    max_new_tokens: int,
    lockstep: int,
    generations: int,
    noise: str = "counter",
) -> dict:
    """`generations` generations of Canonical ES on 2 workers: the tokens/s of the measured ones
    and each worker's peak PSS."""
    import ray

    from es_ray.api import train

    sets = {
        "seed": 0,
        "llm.model": str(model),
        "llm.task_kwargs": TASK,
        "llm.problems": problems,
        "llm.max_new_tokens": max_new_tokens,
        "optimizer.name": "canonical",
        "optimizer.lam": lam,
        "optimizer.mu": lam // 4,
        "optimizer.sigma": 0.01,
        "noise.source": noise,
        "workers.num": 2,
        "eval.episodes": 0,
        "checkpoint.every": None,
        "stop.generations": generations,
        "stop.eval_return": None,
    }
    if lockstep > 1:
        sets.update({"optimizer.noise": "lowrank", "optimizer.rank": 1, "workers.lockstep": lockstep})
    try:
        with PeakPSS(worker_pids(out), every_s=1.0) as sampler:
            run = train(config=None, out=out, overrides=sets, echo=lambda *_: None)
    finally:
        ray.shutdown()
    rows = run.metrics
    walls = [b["time_s"] - a["time_s"] for a, b in zip(rows, rows[1:], strict=False)]
    tokens = [b["frames"] - a["frames"] for a, b in zip(rows, rows[1:], strict=False)]
    rates = [t / w for t, w in zip(tokens, walls, strict=True)]
    return {
        "lockstep": lockstep,
        "noise": noise,
        "generation_wall_s": statistics.median(walls),
        "tokens_per_generation": statistics.median(tokens),
        "tokens_per_s": statistics.median(rates),
        "worker_peak_pss_mib": sorted(p / MIB for p in sampler.peak.values()),
    }


def language_models(quick: bool = False, cores: int = 2) -> list[dict]:
    """Each size: plain, full rank (counters, table), low-rank lockstep (K = λ / 2: a worker's
    whole share in one batch) and the full-rank ceiling, with the ratios to plain. This
    machine's speed drifts within minutes, so plain is measured before, between and after the
    ES runs, and its figure is the median of all those walls."""
    lam, problems, tokens = (8, 2, 4) if quick else (16, 8, 16)
    sizes = ["25M"] if quick else list(SIZES)
    generations = 2 if quick else 4
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for size in sizes:
            model = make_model(Path(tmp) / size, size)
            walls, runs = [], {}
            paths = (
                ("full_rank", 1, "counter"),
                ("full_rank_table", 1, "table"),
                ("lowrank_lockstep", lam // 2, "counter"),
                (None, 0, None),
            )
            for path, lockstep, noise in paths:
                base = plain(model, lam * problems, tokens, cores)
                walls += base["walls_s"]
                if path:
                    where = Path(tmp) / f"{size}-{path}"
                    runs[path] = es(model, where, lam, problems, tokens, lockstep, generations, noise)
            ceiling = full_rank_ceiling(model, problems, tokens, cores, repeats=2 if quick else 5)
            wall = statistics.median(walls)
            base = {"tokens": base["tokens"], "walls_s": walls, "wall_s": wall, "tokens_per_s": base["tokens"] / wall}
            weights_mib = Path(model, "model.safetensors").stat().st_size / MIB
            rows.append(
                {
                    "size": size,
                    "weights_mib": weights_mib,
                    "lambda": lam,
                    "problems": problems,
                    "max_new_tokens": tokens,
                    "plain": base,
                    **runs,
                    "full_rank_ceiling": ceiling,
                    "full_rank_over_plain": runs["full_rank"]["tokens_per_s"] / base["tokens_per_s"],
                    "full_rank_table_over_plain": runs["full_rank_table"]["tokens_per_s"] / base["tokens_per_s"],
                    "ceiling_over_plain": ceiling["tokens_per_s"] / base["tokens_per_s"],
                    "lowrank_over_plain": runs["lowrank_lockstep"]["tokens_per_s"] / base["tokens_per_s"],
                    "measured_at": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                }
            )
    return rows
