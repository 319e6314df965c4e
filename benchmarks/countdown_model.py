"""A small language model that can learn Countdown, made here: a GPT-2-shaped model of about a
million parameters and a character tokenizer, pretrained (supervised) on solver-made answers to
es_ray's own Countdown problems, to a held-out accuracy with room to improve either way.

    python benchmarks/countdown_model.py [--cache DIR] [--steps N] [--seed S] [--json OUT]

The problems are es_ray.envs.text_tasks.Countdown's with the keywords of TASK (3 numbers in
[1, 9], targets in [1, 30], a short prompt); each training example is a problem's prompt, the
first expression the solver finds (`solve`) and the end-of-text token, the loss on the answer's
tokens only. The held-out accuracy is Countdown's own reward (1: a correct expression) of greedy
completions of problems drawn from another seed. The model and tokenizer are written with
`save_pretrained` under `--cache`/<the hash of the settings>, and made once: a second call with
the same settings reads the saved one. The weights are not committed.
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import sys
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TASK = {"count": 3, "low": 1, "high": 9, "max_target": 30, "template": "{numbers} to {target}: "}
MODEL = {"n_embd": 128, "n_layer": 4, "n_head": 4, "n_positions": 64}
TRAIN = {"steps": 300, "batch": 64, "lr": 3e-3, "warmup": 100, "examples": 20_000, "seed": 0}
HELD_OUT_SEED = 10_007  # problems for the accuracy, apart from the training ones
HELD_OUT = 256
MAX_NEW_TOKENS = 12
DEFAULT_CACHE = Path.home() / ".cache" / "es_ray" / "countdown_small"
_OPS = ("+", "-", "*", "/")


def solve(numbers, target) -> str | None:
    """The first expression (numbers in the order of itertools.permutations, operators in the
    order + - * /, a∘(b∘c) before (a∘b)∘c) that uses each number once and equals `target`."""

    def value(a, op, b):
        if op == "/":
            return None if b == 0 else a / b
        return {"+": a + b, "-": a - b, "*": a * b}[op]

    def exprs(items):
        if len(items) == 1:
            yield str(items[0][0]), items[0][1]
            return
        for cut in range(1, len(items)):
            for left, lv in exprs(items[:cut]):
                for right, rv in exprs(items[cut:]):
                    for op in _OPS:
                        v = None if lv is None or rv is None else value(lv, op, rv)
                        if v is not None:
                            yield f"({left}{op}{right})", v

    for order in itertools.permutations(numbers):
        for text, v in exprs([(n, Fraction(n)) for n in order]):
            if v == target:
                return text[1:-1] if text.startswith("(") and text.endswith(")") else text
    return None


def settings_hash(settings: dict) -> str:
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:12]


def examples(task, n: int, seed: int) -> list[tuple[str, str]]:
    """(prompt, answer) for `n` problems drawn from `seed` (every Countdown problem has one)."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        p = task.problem(rng)
        answer = solve(p.numbers, p.target)
        if answer is not None:
            out.append((p.prompt, answer))
    return out


def accuracy(model, tokenizer, task, problems) -> float:
    """The share of `problems` whose greedy completion (es_ray's own, one batched generate)
    Countdown rewards 1: a correct expression."""
    from es_ray.policies.causal_lm import greedy_completions

    done = greedy_completions(model, tokenizer, [p.prompt for p in problems], MAX_NEW_TOKENS)
    return float(np.mean([task.reward(p, text) == 1.0 for p, (text, _) in zip(problems, done, strict=True)]))


def pretrain(settings: dict, out: Path, say=print) -> dict:
    import torch
    from transformers import GPT2Config, GPT2LMHeadModel

    from es_ray.envs.text_tasks import Countdown
    from es_ray.policies.causal_lm import character_tokenizer

    task, train = Countdown(**settings["task"]), settings["train"]
    torch.manual_seed(train["seed"])
    tokenizer, vocab = character_tokenizer()
    model = GPT2LMHeadModel(GPT2Config(vocab_size=vocab, **settings["model"], bos_token_id=0, eos_token_id=0))
    eos = tokenizer.eos_token_id
    model.config.bos_token_id = model.config.eos_token_id = model.config.pad_token_id = eos
    data = examples(task, train["examples"], train["seed"])
    rows = []
    for prompt, answer in data:
        p, a = tokenizer(prompt)["input_ids"], tokenizer(answer)["input_ids"] + [eos]
        rows.append((p + a, len(p)))
    width = max(len(ids) for ids, _ in rows)
    ids = torch.full((len(rows), width), eos, dtype=torch.long)
    labels = torch.full((len(rows), width), -100, dtype=torch.long)
    for i, (seq, start) in enumerate(rows):
        ids[i, : len(seq)] = torch.tensor(seq)
        labels[i, start : len(seq)] = torch.tensor(seq[start:])  # the answer and its end only
    opt = torch.optim.AdamW(model.parameters(), lr=train["lr"], weight_decay=0.01)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / train["warmup"]) * max(0.05, 1 - s / train["steps"])
    )
    gen = torch.Generator().manual_seed(train["seed"])
    t0 = time.time()
    model.train()
    for step in range(train["steps"]):
        batch = torch.randint(len(rows), (train["batch"],), generator=gen)
        loss = model(input_ids=ids[batch], labels=labels[batch]).loss
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        if step % 250 == 0 or step == train["steps"] - 1:
            say(f"step {step}: loss {loss.item():.3f} ({time.time() - t0:.0f} s)")
    model.eval()
    rng = np.random.default_rng(HELD_OUT_SEED)
    held_out = [task.problem(rng) for _ in range(HELD_OUT)]
    acc = accuracy(model, tokenizer, task, held_out)
    out.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(out)
    tokenizer.save_pretrained(out)
    facts = {
        "settings": settings,
        "parameters": sum(p.numel() for p in model.parameters()),
        "held_out_accuracy": acc,
        "held_out": HELD_OUT,
        "train_s": time.time() - t0,
        "made_at": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    (out / "countdown_model.json").write_text(json.dumps(facts, indent=1) + "\n")
    return facts


def made(cache: Path, steps: int | None = None, seed: int = 0, say=print) -> tuple[Path, dict]:
    """The model of these settings: read from `cache` if made before, else pretrained now."""
    settings = {"task": TASK, "model": MODEL, "train": {**TRAIN, "seed": seed, **({"steps": steps} if steps else {})}}
    out = cache / settings_hash(settings)
    facts_file = out / "countdown_model.json"
    if facts_file.exists():
        return out, json.loads(facts_file.read_text())
    say(f"pretraining the Countdown model into {out} …")
    return out, pretrain(settings, out, say)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cache", type=Path, default=DEFAULT_CACHE)
    p.add_argument("--steps", type=int)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    path, facts = made(args.cache, args.steps, args.seed)
    latest = args.cache / "latest"
    if latest.is_symlink() or latest.exists():
        latest.unlink()
    latest.symlink_to(path.name)  # what configs/llm/countdown_small.yaml loads
    print(json.dumps({"path": str(path), **facts}))
    if args.json:
        args.json.write_text(json.dumps({"path": str(path), **facts}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
