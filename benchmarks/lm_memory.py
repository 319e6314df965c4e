"""What loading a language model adds to a process's memory (USS), after the libraries a worker
imports: a tiny GPT-2 and a GPT-2-small-sized one (124M), both made locally with random weights.

    python benchmarks/lm_memory.py tiny
    python benchmarks/lm_memory.py gpt2
"""

import gc
import os
import sys
import tempfile
from types import SimpleNamespace

import psutil


def uss() -> float:
    return psutil.Process(os.getpid()).memory_full_info().uss / 2**20


def main() -> None:
    base = uss()
    import ray  # noqa: F401  (what a worker imports)
    import torch  # noqa: F401
    import transformers  # noqa: F401

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
    from es_ray.policies.causal_lm import CausalLM, make_random_model

    libs = uss()
    tmp = tempfile.mkdtemp()
    shape = (
        {} if sys.argv[1:] == ["tiny"] else dict(n_embd=768, n_layer=12, n_head=12, n_positions=1024, vocab_size=50257)
    )
    path = make_random_model(f"{tmp}/model", seed=0, **shape)
    gc.collect()
    before = uss()
    lm = CausalLM(SimpleNamespace(model=str(path)))
    gc.collect()
    after = uss()
    lm.complete(["Using the numbers [3, 5, 7], create an equation that equals 15. Answer: "], 8)
    gc.collect()
    print(
        f"{lm.buffer.size:,} parameters ({lm.buffer.nbytes / 2**20:.0f} MiB); USS: python {base:.0f} MiB, "
        f"with the libraries {libs:.0f}, before loading {before:.0f}, after {after:.0f} (+{after - before:.0f}), "
        f"after a completion {uss():.0f} MiB"
    )


if __name__ == "__main__":
    main()
