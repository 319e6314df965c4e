# Countdown on the small model made here (benchmarks/countdown_model.py: a GPT-2 of 0.8M
# parameters and a character tokenizer, pretrained on solver-made answers to these problems),
# with Qiu et al. 2025's ES settings (N = 30, σ = 0.001, α = 5e-4, plain gradient step):
#
#   python benchmarks/countdown_model.py          # once: pretrains and caches the model
#   es-ray train configs/llm/countdown_small.yaml
#
# The task's keywords are the ones the model was pretrained on (countdown_model.TASK).
name: countdown_small
seed: 0
llm:
  model: ~/.cache/es_ray/countdown_small/latest
  task: countdown
  task_kwargs:
    count: 3
    low: 1
    high: 9
    max_target: 30
    template: "{numbers} to {target}: "
  problems: 8          # problems per candidate's episode: its return is their mean reward
  max_new_tokens: 12
optimizer:
  name: openai
  lam: 30              # N = 30
  sigma: 0.001
  lr: 0.0005           # α
  step: sgd
  momentum: 0.0        # the paper's plain step
  weight_decay: 0.0
  divide_by_sigma: false
  batch_size: 1
noise:
  source: counter
workers:
  num: 2
eval:
  episodes: 4          # 4 × 8 held-out-style problems of θ_t every eval.every generations
  every: 5
checkpoint:
  every: 10
stop:
  generations: 200
