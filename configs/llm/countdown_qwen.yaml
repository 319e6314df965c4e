# ES fine-tuning of a language model on Countdown, after Qiu et al. 2025 ("Evolution Strategies at
# Scale: LLM Fine-Tuning Beyond Reinforcement Learning"): a population of 30, σ = 0.001, step size
# α = 5e-4 on the plain ES gradient (1/N) Σ R ε (no division by σ), greedy decoding, each
# perturbation made again from its seed layer by layer and never stored (noise.source: counter),
# θ held by the nodes, which apply the driver's step plan themselves (workers.theta: node).
# Differences from the paper: the returns are centered ranks (OpenAI ES) where the paper z-scores
# them, and the 30 offspring are 15 mirrored pairs. Countdown's problems are made locally
# (es_ray.envs.text_tasks): 3 numbers from 1 to 100, a target from 1 to 100; the reward reads the
# completion's first line as the expression (1 correct, 0.1 well formed).
# The model must be on every node: a hub id is resolved from each node's Hugging Face cache (or
# the hub, where it can be reached); a local save_pretrained directory works the same.
name: countdown_qwen
seed: 0
llm:
  model: Qwen/Qwen2.5-0.5B-Instruct
  task: countdown
  task_kwargs:
    count: 3
    low: 1
    high: 100
    max_target: 100
  problems: 8          # problems per candidate's episode: its return is their mean reward
  max_new_tokens: 64
optimizer:
  name: openai
  lam: 30              # N = 30
  sigma: 0.001
  lr: 0.0005           # α
  step: sgd
  momentum: 0.0        # the paper's plain step
  weight_decay: 0.0
  divide_by_sigma: false
  batch_size: 1        # the update sums one perturbation at a time: scratch of one layer (the 136M-entry
                       # embedding, 545 MB), where stacking the 15 pairs would hold 15 of them (8.2 GB)
noise:
  source: counter      # no table: θ has 494M parameters
workers:
  theta: node
eval:
  episodes: 1
checkpoint:
  every: 10
stop:
  generations: 500
