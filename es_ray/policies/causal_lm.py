"""A Hugging Face causal language model as the policy (`llm.model`): θ is its parameters, one
float32 vector, and the model's tensors are views of that vector, so writing a candidate
θ + σε into it (layer by layer, with counter noise) is all a perturbation takes: the model's
weights exist once in a worker. Completions are greedy (`generate` with do_sample=False), a batch of prompts at once.

    lm = CausalLM(LLMConfig(model="path/to/model"))     # from_pretrained: a local directory or a hub id
    search.write(noise, perturbation, out=lm.buffer)    # the candidate, in place
    lm.complete(["Using the numbers [3, 5], …", …], 16)  # its greedy completions, one batch

`make_random_model` writes a GPT-2 of random weights and a character tokenizer with
`save_pretrained`, made here from a seed: nothing is downloaded (the tests,
examples/llm_countdown.py and benchmarks/large_model.py use it).
Needs the `[llm]` extra (transformers).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from es_ray.errors import ConfigError


def _quiet_transformers() -> None:
    """No progress bars or advice on stderr: a worker loads the model once, every run alike."""
    from transformers.utils import logging as hf_logging

    hf_logging.set_verbosity_error()
    hf_logging.disable_progress_bar()


class CausalLM:
    """The model and its tokenizer, loaded once; `buffer` (float32, d) holds θ of the
    parameters in `model.parameters()` order (tied weights once), `param_shapes` their shapes.

    Each loaded tensor is copied into its slice of the buffer and let go of at once, so loading
    holds about one model (not the loaded one and the buffer whole, two). `weights=False`: the
    loaded weights are not kept at all, and the buffer is memory not yet touched (a worker's
    evaluator writes every candidate into it, or holds θ_t: the weights as loaded never play),
    so a worker that plays low-rank candidates on θ_t never holds a model of its own."""

    def __init__(self, cfg, weights: bool = True):
        import torch
        from transformers import AutoModelForCausalLM, AutoTokenizer

        torch.set_num_threads(1)  # one CPU per worker, as Ray gives it
        _quiet_transformers()
        source = str(Path(cfg.model).expanduser()) if cfg.model.startswith("~") else cfg.model
        self.tokenizer = AutoTokenizer.from_pretrained(source)
        model = AutoModelForCausalLM.from_pretrained(source, dtype=torch.float32)
        model.eval()
        self.params = list(model.parameters())
        self.param_shapes = [tuple(int(n) for n in p.shape) for p in self.params]
        self.dim = sum(p.numel() for p in self.params)
        self._buffer = np.empty(self.dim, dtype=np.float32)  # its pages are taken as they are written
        flat = torch.from_numpy(self._buffer)
        offset = 0
        for p in self.params:  # each a view of its slice: θ written there is the model's weights
            n = p.numel()
            if weights:
                flat[offset : offset + n] = p.detach().reshape(-1)
            p.data = flat[offset : offset + n].view(p.shape)  # the loaded tensor goes
            offset += n
        self.model = model
        self.eos = self.tokenizer.eos_token_id
        # a batch's prompts are padded on the left, so that every sequence's next token is last
        self.tokenizer.padding_side = "left"
        require_pad_token(self.tokenizer, cfg.model)  # a local model is refused before Ray starts (es_ray.play.kinds)

    def _point(self, theta: np.ndarray) -> None:
        """Every parameter tensor a view of its slice of `theta` (float32, d)."""
        import warnings

        import torch

        with warnings.catch_warnings():  # θ_t from the object store is read-only; a forward only reads it
            warnings.simplefilter("ignore", UserWarning)
            flat = torch.from_numpy(theta)
        offset = 0
        for p, shape in zip(self.params, self.param_shapes, strict=True):  # shapes kept: `let_go` empties them
            n = math.prod(shape)
            p.data = flat[offset : offset + n].view(shape)
            offset += n

    @property
    def buffer(self) -> np.ndarray:
        """θ of the model's weights, to write a candidate into (made again after `hold`)."""
        if self._buffer is None:
            self._buffer = np.empty(self.dim, dtype=np.float32)
            self._point(self._buffer)
        return self._buffer

    def hold(self, theta: np.ndarray) -> None:
        """The weights become views of `theta` (θ_t as mapped from the node's object store,
        read-only, shared by the node's workers) and the model's own buffer is let go: a worker
        that only adds low-rank terms (es_ray.policies.lowrank_lm) holds no weights of its own.
        θ_t stays mapped (and pinned in the store) until `let_go`, the next `hold` or `buffer`."""
        self._point(theta)
        self._buffer = None

    def let_go(self) -> None:
        """The weights point at nothing until the next `hold` or `buffer`: a held θ_t is no
        longer mapped, so the store can free it once the driver puts θ_{t+1}."""
        import torch

        empty = torch.empty(0)
        for p in self.params:
            p.data = empty
        self._buffer = None

    @property
    def theta0(self) -> np.ndarray:
        return self.buffer.copy()

    def complete(self, prompts: list[str], max_new_tokens: int) -> list[tuple[str, int]]:
        """The greedy completions of `prompts` by this model (`greedy_completions`)."""
        return greedy_completions(self.model, self.tokenizer, prompts, max_new_tokens)


def require_pad_token(tokenizer, model: str) -> None:
    """ConfigError on llm.model unless `tokenizer` pads: a batch of prompts needs a pad token."""
    if tokenizer.pad_token_id is None:
        raise ConfigError(
            "llm.model",
            f"{model!r} has a tokenizer without a pad token: a batch of prompts cannot be padded",
            "a tokenizer with a pad token (tokenizer.pad_token = tokenizer.eos_token, then save_pretrained)",
        )


def greedy_completions(model, tokenizer, prompts: list[str], max_new_tokens: int) -> list[tuple[str, int]]:
    """The greedy completions of `prompts`, in one batched `generate` (left padding, with the
    attention mask; each sequence ends at its first end-of-text token or after
    `max_new_tokens`): (text, tokens generated, the end-of-text token counted) for each. A
    sequence's tokens depend on the whole batch (its padding, its companions' shapes in the
    kernels), so a caller that needs the same tokens on every worker always completes the same
    prompts together. What every arm of a comparison evaluates with (benchmarks/es_vs_grpo.py)."""
    import torch

    eos, pad = tokenizer.eos_token_id, tokenizer.pad_token_id
    side, tokenizer.padding_side = tokenizer.padding_side, "left"  # every sequence's next token last
    try:
        ids = tokenizer(prompts, return_tensors="pt", padding=True)
    finally:
        tokenizer.padding_side = side
    with torch.inference_mode():
        out = model.generate(**ids, max_new_tokens=max_new_tokens, do_sample=False, eos_token_id=eos, pad_token_id=pad)
    completions = []
    for row in out[:, ids["input_ids"].shape[1] :]:
        ends = (row == eos).nonzero()
        n = int(ends[0, 0]) + 1 if len(ends) else int(row.numel())
        completions.append((tokenizer.decode(row[:n], skip_special_tokens=True), n))
    return completions


class LanguageModelParams:
    """What the driver asks of a policy, for a language model: θ₀ (the model's weights), the
    parameter shapes; no policy state. Made by training worker 0, so the driver needs no torch."""

    statistic = None
    state_names: tuple[str, ...] = ()

    def __init__(self, cfg):
        lm = CausalLM(cfg)
        # the loaded model's own buffer, not a copy: the model goes with `lm`, the buffer stays as θ₀
        self.theta0, self.shapes = lm.buffer, lm.param_shapes

    def param_shapes(self) -> list[tuple[int, ...]]:
        return list(self.shapes)

    def init_theta(self, rng: np.random.Generator) -> np.ndarray:
        """θ₀, the model as loaded (fine-tuning starts there): the loaded buffer itself, not a
        copy. These parameters exist to hand θ₀ over (es_ray.play.players.policy_facts), and a
        copy would hold a second model's worth of memory at once in worker 0, beside the
        object-store copy that the hand-over makes."""
        return self.theta0

    def initial_state(self, env, rng: np.random.Generator) -> dict:
        return {}


EOS = "<|endoftext|>"


# Qwen2.5's shapes (its released configs, tied embeddings, the 151,936-token vocabulary); with
# random weights made here: no weights can be downloaded on a machine without the hub
QWEN25_SHAPES = {
    "0.5B": dict(
        hidden_size=896, intermediate_size=4864, num_hidden_layers=24, num_attention_heads=14, num_key_value_heads=2
    ),
    "1.5B": dict(
        hidden_size=1536, intermediate_size=8960, num_hidden_layers=28, num_attention_heads=12, num_key_value_heads=2
    ),
}


def character_tokenizer(vocab_size: int | None = None):
    """A character tokenizer over printable ASCII and end-of-text, padded with unused tokens to
    `vocab_size` rows (a real model's embedding size with a tokenizer made here)."""
    from tokenizers import Regex, Tokenizer, decoders, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    vocab = {EOS: 0, **{chr(c): i + 1 for i, c in enumerate(range(32, 127))}}
    vocab.update({f"<unused{k}>": k for k in range(len(vocab), vocab_size or len(vocab))})
    chars = Tokenizer(models.WordLevel(vocab, unk_token=EOS))
    chars.pre_tokenizer = pre_tokenizers.Split(Regex("."), behavior="isolated")
    chars.decoder = decoders.Fuse()
    return PreTrainedTokenizerFast(tokenizer_object=chars, eos_token=EOS, unk_token=EOS, pad_token=EOS), len(vocab)


def make_random_qwen2(path: str | Path, size: str = "0.5B", seed: int = 0, dtype: str = "float32") -> Path:
    """A Qwen2-shaped model of Qwen2.5-`size`'s shape (QWEN25_SHAPES) with random weights from
    `seed` and the character tokenizer at its 151,936-row vocabulary, saved in `path` with
    save_pretrained (safetensors); returns the path."""
    import torch
    from transformers import Qwen2Config, Qwen2ForCausalLM

    _quiet_transformers()
    path = Path(path)
    tokenizer, vocab_size = character_tokenizer(151_936)
    config = Qwen2Config(
        vocab_size=vocab_size,
        max_position_embeddings=32_768,
        tie_word_embeddings=True,
        bos_token_id=0,
        eos_token_id=0,
        **QWEN25_SHAPES[size],
    )
    torch.manual_seed(seed)
    with torch.device("meta"):  # no weights yet: made in place below, one tensor at a time
        model = Qwen2ForCausalLM(config)
    model = model.to_empty(device="cpu").to(getattr(torch, dtype))
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith("norm.weight") or "layernorm" in name:
                p.fill_(1.0)
            elif name.endswith(".bias"):
                p.zero_()
            else:
                p.normal_(0.0, config.initializer_range)
    model.tie_weights()
    model.save_pretrained(path)
    tokenizer.save_pretrained(path)
    return path


def make_random_model(
    path: str | Path,
    seed: int = 0,
    n_embd: int = 32,
    n_layer: int = 2,
    n_head: int = 2,
    n_positions: int = 512,
    vocab_size: int | None = None,
) -> Path:
    """A GPT-2 of random weights (from `seed`) and a character tokenizer over printable ASCII
    (and end-of-text), saved in `path` with save_pretrained, for `llm.model: <path>`; returns the
    path. The defaults make a tiny model (45k parameters) that can learn the easiest Countdown;
    GPT-2 small's shape (n_embd 768, 12 layers and heads, 1,024 positions, vocab_size 50,257,
    the tokens past the characters unused) makes its 124M parameters."""
    import torch
    from transformers import GPT2Config, GPT2LMHeadModel

    _quiet_transformers()
    path = Path(path)
    tokenizer, vocab_len = character_tokenizer(vocab_size)
    config = GPT2Config(
        vocab_size=vocab_len,
        n_positions=n_positions,
        n_embd=n_embd,
        n_layer=n_layer,
        n_head=n_head,
        bos_token_id=0,
        eos_token_id=0,
    )
    torch.manual_seed(seed)
    GPT2LMHeadModel(config).save_pretrained(path)
    tokenizer.save_pretrained(path)
    return path
