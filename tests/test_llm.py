"""A language model as the policy (`llm:`), on a text task made locally (es_ray.envs.text_tasks).

In the fast tier: Countdown's problems can be solved and its reward tells a solution, a
well-formed attempt and anything else apart; a tiny GPT-2 made here (random weights,
save_pretrained) loads with its weights as views of θ's buffer, so that writing a candidate
there is the model; its greedy completion is `generate`'s; bad `llm` keys are one error. With
Ray: the pipeline end to end, its reward rising from zero on a task the tiny model can learn,
θ bit-identical on 1 worker and on 2 whose node holds θ (`workers.theta: node`), resumed, and
training worker 0 handing θ₀ over by reference, and an evaluator's model
holding no weights until a candidate is written.
"""

import os

import numpy as np
import pytest

from es_ray.config import load_config
from es_ray.envs.text_tasks import Countdown, Problem, check_task
from es_ray.errors import ConfigError
from es_ray.registry import TASKS


@pytest.mark.unit
def test_countdown_problems_are_reachable_and_seeded():
    task = Countdown(count=3, low=1, high=12)
    a = [task.problem(np.random.default_rng(5)) for _ in range(3)]
    assert a[0] == Countdown(count=3, low=1, high=12).problem(np.random.default_rng(5))
    for seed in range(200):
        p = task.problem(np.random.default_rng(seed))
        assert len(p.numbers) == 3 and all(1 <= n <= 12 for n in p.numbers) and 1 <= p.target <= 100
        assert f"[{', '.join(map(str, p.numbers))}]" in p.prompt and str(p.target) in p.prompt


@pytest.mark.unit
def test_countdown_reward_tells_a_solution_from_an_attempt_and_from_anything_else():
    task = Countdown()
    p = Problem("…", (3, 5, 7), 22)
    assert task.reward(p, "3*5+7") == 1.0
    assert task.reward(p, " (7+3)*5-28 = 22\nmore") == 0.0  # 28 is not given
    assert task.reward(p, "7*3+5 = 26") == 0.1  # well formed, each number once, wrong value
    assert task.reward(p, "3+5") == 0.1  # some numbers: well formed, not the answer
    assert task.reward(p, "3+5+7+3") == 0.0  # 3 twice
    assert task.reward(p, "3*5+7 is it") == 1.0  # the expression ends where text begins
    assert task.reward(p, "the answer") == 0.0
    assert task.reward(p, "3*(5+") == 0.0
    assert task.reward(p, "5/(7-7)") == 0.0
    assert task.reward(Problem("…", (2,), 2), "2") == 1.0
    with pytest.raises(TypeError, match="problem"):
        check_task(object)
    assert TASKS.get("countdown") is Countdown


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    from es_ray.policies.causal_lm import make_random_model

    return make_random_model(tmp_path_factory.mktemp("llm") / "tiny", seed=0)


@pytest.fixture(scope="module")
def model_and_theta(tmp_path_factory):
    """A 3.3M-parameter GPT-2 made here, large enough that its θ stands out of a process's other
    memory, and its weights as `from_pretrained` loads them, in parameters() order."""
    from transformers import AutoModelForCausalLM

    from es_ray.policies.causal_lm import make_random_model

    model = make_random_model(tmp_path_factory.mktemp("llm") / "medium", seed=1, n_embd=256, n_layer=4, n_head=4)
    params = AutoModelForCausalLM.from_pretrained(model).parameters()
    return model, np.concatenate([p.detach().numpy().ravel() for p in params])


@pytest.mark.unit
def test_the_models_weights_are_views_of_thetas_buffer_and_it_decodes_as_generate(tiny_model):
    import torch
    from transformers import AutoModelForCausalLM

    from es_ray.policies.causal_lm import CausalLM, LanguageModelParams

    cfg = load_config(None, [f"llm.model={tiny_model}"]).llm
    lm = CausalLM(cfg)
    reference = AutoModelForCausalLM.from_pretrained(tiny_model)
    assert lm.buffer.size == reference.num_parameters()
    assert np.array_equal(LanguageModelParams(cfg).theta0, lm.buffer)
    prompt = "[3, 5]->8:"
    ids = lm.tokenizer(prompt, return_tensors="pt")
    with torch.inference_mode():
        expected = reference.generate(**ids, max_new_tokens=6, do_sample=False, pad_token_id=0, eos_token_id=0)
    [(text, tokens)] = lm.complete([prompt], 6)
    assert text == lm.tokenizer.decode(expected[0, ids["input_ids"].shape[1] :], skip_special_tokens=True)
    assert tokens == expected.shape[1] - ids["input_ids"].shape[1]
    # a candidate written into the buffer is the model: another θ, another completion, and back
    theta0 = lm.buffer.copy()
    lm.buffer[:] = np.random.default_rng(1).standard_normal(lm.buffer.size).astype(np.float32)
    assert lm.complete([prompt], 6)[0][0] != text
    lm.buffer[:] = theta0
    assert lm.complete([prompt], 6) == [(text, tokens)]


@pytest.mark.unit
def test_the_facts_hand_over_the_loaded_buffer_as_theta0_without_a_second_copy(model_and_theta):
    # worker 0 makes the facts of a language model run: a second θ-sized copy at that moment
    # would be a whole model's worth of memory more, beside the object-store copy of θ₀
    import tracemalloc

    from es_ray.play.players import policy_facts

    model, expected = model_and_theta
    tracemalloc.start()  # numpy's buffers are traced (torch's own are not)
    try:
        facts = policy_facts(load_config(None, [f"llm.model={model}"]), fresh=True)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert np.array_equal(facts.theta0, expected)  # the model as loaded, in parameters() order
    assert facts.fresh_state == {}
    assert peak < 1.5 * expected.nbytes, f"{peak / expected.nbytes:.2f} θ traced at the peak"


@pytest.mark.unit
def test_a_candidate_is_written_from_theta_so_nothing_is_left_to_restore(tiny_model):
    """A worker writes θ_t + σε into the model's buffer from θ_t, which it only reads (the node's
    copy in the object store, read-only): after any candidates the buffer is θ_t again to the
    bit on the unperturbed offspring, and a candidate played again is the same bits and text."""
    from es_ray.optimizers.counter_noise import CounterNoise
    from es_ray.optimizers.noise import Perturbation
    from es_ray.optimizers.search import IsotropicSearch
    from es_ray.policies.causal_lm import CausalLM

    lm = CausalLM(load_config(None, [f"llm.model={tiny_model}"]).llm)
    theta = lm.theta0.copy()
    theta.flags.writeable = False
    search, noise = IsotropicSearch(theta, 0.5), CounterNoise(7, lm.param_shapes)
    prompt = "[3, 5]->8:"
    first = search.write(noise, Perturbation(11, +1), out=lm.buffer).copy()
    text = lm.complete([prompt], 6)
    assert all(not np.array_equal(first[a:b], theta[a:b]) for a, b in noise.layers)  # every layer moved
    for index, sign in ((12, -1), (11, -1), (2**62, +1)):
        search.write(noise, Perturbation(index, sign), out=lm.buffer)
        lm.complete([prompt], 6)
    search.write(noise, Perturbation(0, 0), out=lm.buffer)
    assert np.array_equal(lm.buffer.view(np.uint32), theta.view(np.uint32))
    search.write(noise, Perturbation(11, +1), out=lm.buffer)
    assert np.array_equal(lm.buffer.view(np.uint32), first.view(np.uint32))
    assert lm.complete([prompt], 6) == text


@pytest.fixture(scope="module")
def tiny_qwen(tmp_path_factory):
    """A Qwen2 of random weights (RMSNorm, Linear layers with and without bias, an output layer
    of its own) with the character tokenizer of `make_random_model`, made here."""
    import torch
    from transformers import Qwen2Config, Qwen2ForCausalLM

    from es_ray.policies.causal_lm import make_random_model

    path = make_random_model(tmp_path_factory.mktemp("llm") / "qwen", seed=0)
    config = Qwen2Config(
        vocab_size=96,
        hidden_size=32,
        intermediate_size=64,
        num_hidden_layers=2,
        num_attention_heads=4,
        num_key_value_heads=2,
        max_position_embeddings=256,
        tie_word_embeddings=False,
        bos_token_id=0,
        eos_token_id=0,
    )
    torch.manual_seed(0)
    Qwen2ForCausalLM(config).save_pretrained(path)
    return path


PROMPTS = ["[3, 5]->8:", "1->1:", "Using the numbers [2, 9], make 11: ", "q", "12+7=", "[1]->1:"]


@pytest.mark.unit
def test_a_batch_of_prompts_completes_as_each_prompt_alone(tiny_model):
    """Left padding and the attention mask: every prompt of a batch, short or long, gets the
    completion it gets alone; each ends at its own end-of-text token."""
    from es_ray.policies.causal_lm import CausalLM

    lm = CausalLM(load_config(None, [f"llm.model={tiny_model}"]).llm)
    # end-of-text's embedding (tied to its output row) where "k"'s was, stronger: the random
    # model, which writes runs of "k" after some prompts, ends those instead
    wte = lm.buffer[: lm.param_shapes[0][0] * lm.param_shapes[0][1]].reshape(lm.param_shapes[0])
    wte[lm.eos] = 1.5 * wte[lm.tokenizer.convert_tokens_to_ids("k")]
    alone = [lm.complete([p], 12)[0] for p in PROMPTS]
    assert lm.complete(PROMPTS, 12) == alone
    assert len({n for _, n in alone}) > 2 and max(n for _, n in alone) == 12, alone  # some end early, at end-of-text


@pytest.mark.unit
@pytest.mark.parametrize("arch", ["gpt2", "qwen2"])
def test_low_rank_candidates_in_one_forward_are_the_full_rank_candidates(tiny_model, tiny_qwen, arch):
    """K = 3 candidates, P = 2 sequences each, in one forward with their terms added in every
    layer (es_ray.policies.lowrank_lm): each candidate's logits are those of θ_t + cε written
    into the weights (GPT-2: Conv1D, tied embedding and output, positions; Qwen2: RMSNorm, Linear
    with and without bias); after the block, the model is θ_t's again."""
    import torch

    from es_ray.optimizers.lowrank import LowRankLayout
    from es_ray.policies.causal_lm import CausalLM
    from es_ray.policies.lowrank_lm import LowRankCandidates

    lm = CausalLM(load_config(None, [f"llm.model={tiny_model if arch == 'gpt2' else tiny_qwen}"]).llm)
    layout = LowRankLayout(lm.param_shapes, 2)
    candidates = LowRankCandidates(lm.model, layout)
    theta = lm.buffer.copy()
    theta.flags.writeable = False  # as θ_t comes from the object store
    lm.hold(theta)  # the weights are θ_t's memory itself, no buffer of the model's own
    assert all(np.shares_memory(p.detach().numpy(), theta) for p in lm.params)
    rng = np.random.default_rng(0)
    z = [rng.standard_normal(layout.noise_dim).astype(np.float32) for _ in range(3)]
    c = [0.3, -0.3, 0.2]
    ids = lm.tokenizer(PROMPTS, return_tensors="pt", padding=True)
    with torch.inference_mode():
        plain = lm.model(**ids).logits
        candidates.load(z, c, per_candidate=2)
        with candidates.playing():
            batched = lm.model(**ids).logits
        after = lm.model(**ids).logits
    assert torch.equal(after, plain)
    for k in range(3):
        eps = np.empty(theta.size, dtype=np.float32)
        layout.expand(z[k], eps)
        lm.buffer[:] = theta + np.float32(c[k]) * eps  # a buffer again, the candidate written into it
        with torch.inference_mode():
            written = lm.model(**ids).logits[2 * k : 2 * k + 2]
        assert not torch.allclose(written, plain[2 * k : 2 * k + 2], atol=1e-2)  # the candidate moved it
        torch.testing.assert_close(batched[2 * k : 2 * k + 2], written, rtol=0, atol=1e-4)


@pytest.mark.unit
def test_a_model_whose_layer_cannot_take_a_low_rank_term_is_one_error(tmp_path):
    """OPT's positions are an Embedding with a forward of its own (offsets from the attention
    mask): not a layer of the table, so lockstep refuses the model before Ray starts."""
    import torch
    from transformers import OPTConfig, OPTForCausalLM

    from es_ray.play.players import check_playable
    from es_ray.policies.causal_lm import make_random_model

    path = make_random_model(tmp_path / "opt")
    config = OPTConfig(vocab_size=96, hidden_size=16, ffn_dim=32, num_hidden_layers=1, num_attention_heads=2)
    torch.manual_seed(0)
    OPTForCausalLM(config).save_pretrained(path)
    lockstep = [f"llm.model={path}", "optimizer.noise=lowrank", "workers.lockstep=4"]
    with pytest.raises(ConfigError, match="workers.lockstep: 4 with llm.model.*OPTLearnedPositionalEmbedding"):
        check_playable(load_config(None, lockstep))
    check_playable(load_config(None, [f"llm.model={path}"]))  # full rank plays any model


@pytest.mark.unit
def test_bad_llm_keys_are_one_error(tiny_model, tmp_path):
    from es_ray.play.players import check_playable

    with pytest.raises(ConfigError, match="llm.model.*objective.function"):
        load_config(None, [f"llm.model={tiny_model}", "objective.function=sphere", "objective.dim=3"])
    with pytest.raises(ConfigError, match="llm.task: unknown text task 'chess'"):
        load_config(None, [f"llm.model={tiny_model}", "llm.task=chess"])
    with pytest.raises(ConfigError, match="holds no config.json"):
        check_playable(load_config(None, [f"llm.model={tmp_path}"]))
    with pytest.raises(ConfigError, match="llm.task_kwargs: countdown"):
        check_playable(load_config(None, [f"llm.model={tiny_model}", 'llm.task_kwargs={"colour": 1}']))
    check_playable(load_config(None, [f"llm.model={tiny_model}"]))
    # lockstep with θ on the node: a language model's, not an environment's
    node = ["optimizer.noise=lowrank", "workers.lockstep=4", "workers.theta=node", "workers.dispatch=per_node"]
    check_playable(load_config(None, [f"llm.model={tiny_model}", *node]))
    with pytest.raises(ConfigError, match="workers.theta: node with workers.lockstep: 4 .*llm"):
        load_config(None, node)


def test_training_worker_0_returns_theta0_by_reference(ray_local, model_and_theta):
    """θ₀ crosses to the driver through the store, as a reference: never a return value copied
    through the worker's and the driver's memory."""
    import ray

    from es_ray.runtime.worker import Worker

    model, expected = model_and_theta
    config = load_config(None, [f"llm.model={model}"])
    worker = Worker.remote(config, 0)
    try:
        held = ray.get(worker.policy_facts.remote(True, config, 0))
        assert isinstance(held, ray.ObjectRef)  # a reference: the driver maps θ₀ from the store
        assert np.array_equal(ray.get(held).theta0, expected)
    finally:
        ray.kill(worker)


def test_an_evaluator_s_model_holds_no_weights_until_a_candidate_is_written(model_and_theta):
    """`weights=False` (a worker's evaluator): the loaded tensors go and the buffer is untouched
    memory; written with θ, the model completes as the loaded one does."""
    from es_ray.bench.node_memory import uss_outside_shm
    from es_ray.policies.causal_lm import CausalLM

    model, expected = model_and_theta
    cfg = load_config(None, [f"llm.model={model}"]).llm
    loaded = CausalLM(cfg)
    assert np.array_equal(loaded.buffer, expected)  # loading holds the weights once, in the buffer
    grown = []  # the least of three: whatever else this process allocates meanwhile only adds
    for _ in range(3):
        before = uss_outside_shm(os.getpid())
        empty = CausalLM(cfg, weights=False)
        grown.append(uss_outside_shm(os.getpid()) - before)
    assert min(grown) < expected.nbytes / 4, f"{min(grown) / expected.nbytes:.2f} θ held before any candidate"
    empty.buffer[:] = expected
    prompts = ["3 5 8 ->", "1 2 ->"]
    assert empty.complete(prompts, 6) == loaded.complete(prompts, 6)


def _sets(model, generations: int, workers: int, theta: str) -> dict:
    """examples/llm_countdown.py's run, a checkpoint every generation, every one kept."""
    from examples.llm_countdown import overrides

    return {**overrides(model, generations, workers, theta=theta), "checkpoint.every": 1, "checkpoint.keep": None}


@pytest.mark.slow
def test_a_tiny_language_model_learns_countdown_and_theta_is_the_same_on_one_and_two_workers(
    ray_local, tiny_model, tmp_path
):
    from es_ray.api import train
    from es_ray.runs import checkpoint
    from tests.helpers import assert_same_theta, quiet

    # two workers whose node dispatcher holds θ (workers.theta: node), stopped after 2 generations and resumed
    part = train(overrides=_sets(tiny_model, 2, 2, "node"), out=tmp_path / "learn", echo=quiet)
    learnt = train(resume=part.path, overrides={"stop.generations": 30}, echo=quiet)
    rows = learnt.metrics
    assert [r["generation"] for r in rows] == list(range(30))
    assert all(r["train_max"] == 0.0 for r in rows[:3])  # the random model says nothing of use
    assert np.mean([r["train_mean"] for r in rows[-5:]]) >= 0.1, [r["train_mean"] for r in rows]
    assert max(r["eval_return"] for r in rows[-5:]) >= 0.5, [r["eval_return"] for r in rows]
    assert rows[0]["frames"] > 0  # the tokens generated

    # one worker whose driver puts θ: the same θ after 4 generations as the resumed run's checkpoint
    one = train(overrides=_sets(tiny_model, 4, 1, "driver"), out=tmp_path / "one", echo=quiet)
    at_four = [c for c in map(checkpoint.load, checkpoint.list_checkpoints(learnt.path)) if c.generation == 4]
    assert len(at_four) == 1
    assert_same_theta(one, at_four[0])
    assert [r["train_mean"] for r in one.metrics] == [r["train_mean"] for r in rows[:4]]


# r = 4: at r = 1 this run finds no reward in 30 generations
LOCKSTEP = {"optimizer.noise": "lowrank", "optimizer.rank": 4, "workers.lockstep": 4}


@pytest.mark.slow
def test_low_rank_candidates_in_lockstep_learn_countdown_and_theta_is_the_same_on_one_and_two_workers(
    ray_local, tiny_model, tmp_path
):
    """examples/llm_countdown.py's run with low-rank noise (counters), 4 candidates a batched
    `generate`: the reward rises as on the full-rank path; θ is the same on one worker and on
    two whose node holds θ, stopped and resumed (batches are fixed by offspring, not by dealing),
    and a fork of it without changes goes on as the run did."""
    from es_ray.api import train
    from es_ray.runs import checkpoint
    from tests.helpers import assert_same_theta, quiet

    part = train(overrides={**_sets(tiny_model, 2, 2, "node"), **LOCKSTEP}, out=tmp_path / "learn", echo=quiet)
    learnt = train(resume=part.path, overrides={"stop.generations": 30}, echo=quiet)
    rows = learnt.metrics
    assert [r["generation"] for r in rows] == list(range(30))
    means = [r["train_mean"] for r in rows]
    assert np.mean(means[:5]) < 0.02 and np.mean(means[-5:]) >= 0.1, means  # from nearly nothing
    assert max(r["eval_return"] for r in rows[-5:]) >= 0.5, [r["eval_return"] for r in rows]

    one = train(overrides={**_sets(tiny_model, 4, 1, "driver"), **LOCKSTEP}, out=tmp_path / "one", echo=quiet)
    at_four = [c for c in map(checkpoint.load, checkpoint.list_checkpoints(learnt.path)) if c.generation == 4]
    assert_same_theta(one, at_four[0])
    assert [r["train_mean"] for r in one.metrics] == [r["train_mean"] for r in rows[:4]]

    # a fork of generation 4 without changes (lockstep, θ on the node) goes on as the run did
    source = learnt.path / "checkpoints" / "gen_000004"
    forked = train(fork=source, out=tmp_path / "fork", overrides={"stop.generations": 6}, echo=quiet)
    at_six = [c for c in map(checkpoint.load, checkpoint.list_checkpoints(learnt.path)) if c.generation == 6]
    assert_same_theta(forked, at_six[0])
    assert [r["train_mean"] for r in forked.metrics] == [r["train_mean"] for r in rows[:6]]


class RewardRaisingOnSevens:
    """A Countdown whose reward raises on a completion with a 7 in it (a plug-in's bug that
    only some completions reach) and returns None on one with a 9."""

    def __init__(self, **kwargs):
        from es_ray.envs.text_tasks import Countdown

        self.inner = Countdown(**kwargs)

    def problem(self, rng):
        return self.inner.problem(rng)

    def reward(self, problem, completion):
        if "7" in completion:
            raise KeyError("seven")
        if "9" in completion:
            return None
        return self.inner.reward(problem, completion)


class RewardAlwaysRaising(RewardRaisingOnSevens):
    def reward(self, problem, completion):
        raise ZeroDivisionError("no reward today")


class RewardReturningText(RewardRaisingOnSevens):
    def reward(self, problem, completion):
        return "1.0"


@pytest.mark.unit
def test_a_reward_that_raises_or_gives_no_number_is_refused_before_ray_starts(tiny_model):
    from es_ray.play.players import check_playable

    for name, what in [
        ("RewardAlwaysRaising", "raised ZeroDivisionError: no reward today"),
        ("RewardReturningText", "returned '1.0' \\(str\\)"),
    ]:
        config = load_config(None, [f"llm.model={tiny_model}", f"llm.task=tests.test_llm:{name}"])
        with pytest.raises(ConfigError, match=f"llm.task: tests.test_llm:{name}: reward {what}"):
            check_playable(config)
    check_playable(load_config(None, [f"llm.model={tiny_model}", "llm.task=tests.test_llm:RewardRaisingOnSevens"]))


@pytest.mark.unit
def test_a_tokenizer_without_a_pad_token_is_refused(tiny_model, tmp_path):
    import shutil

    from transformers import AutoTokenizer

    from es_ray.play.players import check_playable
    from es_ray.policies.causal_lm import CausalLM

    bare = tmp_path / "no_pad"
    shutil.copytree(tiny_model, bare)
    tokenizer = AutoTokenizer.from_pretrained(bare)
    tokenizer.pad_token = None
    tokenizer.save_pretrained(bare)
    assert AutoTokenizer.from_pretrained(bare).pad_token_id is None
    config = load_config(None, [f"llm.model={bare}"])
    with pytest.raises(ConfigError, match="llm.model: .*no_pad' has a tokenizer without a pad token"):
        check_playable(config)
    with pytest.raises(ConfigError, match="without a pad token"):  # a hub model, found by the worker
        CausalLM(config.llm, weights=False)


@pytest.mark.unit
def test_llm_problems_below_one_is_one_error(tiny_model):
    with pytest.raises(ConfigError, match="llm.problems: 0"):
        load_config(None, [f"llm.model={tiny_model}", "llm.problems=0"])


@pytest.mark.unit
def test_a_reward_that_raises_mid_run_scores_that_completion_0_and_warns_once(tiny_model):
    from es_ray.optimizers.noise import Perturbation
    from es_ray.play.language import LanguageModelEvaluator
    from es_ray.play.protocol import Offspring

    config = load_config(None, [f"llm.model={tiny_model}", "llm.task=tests.test_llm:RewardRaisingOnSevens"])
    evaluator = LanguageModelEvaluator(config, None)
    problem = evaluator.problems(0)[0]
    right = f"{problem.numbers[0]}"
    done = [(problem, "7+7", 3), (problem, right, 1), (problem, "9", 1)]
    with pytest.warns(RuntimeWarning) as caught:
        score = evaluator._score(Offspring(0, Perturbation(0, 0, 0), 0), done)
        again = evaluator._score(Offspring(1, Perturbation(0, 0, 0), 0), done)
    expected = np.mean([0.0, evaluator.task.inner.reward(problem, right), 0.0])
    assert score.ret == pytest.approx(expected) and again.ret == score.ret
    assert len(caught) == 1  # once a worker, however many completions raise
    line = str(caught[0].message)
    assert "raised KeyError" in line and "'7+7'" in line and problem.prompt[:40] in line


@pytest.mark.unit
def test_a_lockstep_chunk_maps_theta_t_for_itself_only(tiny_model):
    """In lockstep the weights are θ_t as the store holds it; kept after the chunk, they pinned
    θ_t in the store beside θ_{t+1} (2 θ). After a chunk no weight maps θ_t, and the next
    chunk plays as the first did."""
    from es_ray.optimizers.noise import Perturbation
    from es_ray.optimizers.search import IsotropicSearch
    from es_ray.play.language import LanguageModelEvaluator
    from es_ray.play.protocol import Offspring
    from es_ray.policies.causal_lm import CausalLM

    sets = [f"llm.model={tiny_model}", "optimizer.noise=lowrank", "optimizer.rank=1", "workers.lockstep=2"]
    sets += ["noise.source=counter", "llm.problems=2", "llm.max_new_tokens=3"]
    evaluator = LanguageModelEvaluator(load_config(None, sets), None)
    theta = CausalLM(load_config(None, sets).llm).buffer.copy()
    theta.flags.writeable = False  # as ray.get maps it
    search = IsotropicSearch(theta, 0.01)
    offspring = [Offspring(k, Perturbation(k // 2 + 1, 1 if k % 2 == 0 else -1, 0), 7 + k) for k in range(4)]
    first = evaluator.play_chunk(search, offspring)
    base = theta.__array_interface__["data"][0]
    for p in evaluator.lm.params:
        if p.numel():
            assert not base <= p.data_ptr() < base + theta.nbytes, "a weight still maps θ_t"
    assert evaluator.play_chunk(search, offspring) == first
