# Enduro, openai: the paper's setting for a 400-CPU cluster (Chrabaszcz et al. 2018, Sec. 4):
# λ = 798 on 399 training workers + 1 evaluation worker, 25k-step episodes, 30 random no-ops,
# 5-hour budget with a checkpoint at the 1-hour / 1-billion-frame mark.
name: enduro_openai
seed: 0
env:
  id: ALE/Enduro-v5
  max_episode_steps: 25000
  noop_max: 30
policy:
  name: nature
  init_std: 0.05
  reference_size: 128
  reference_prob: 0.01
optimizer:
  name: openai
  lam: 798          # 399 mirrored pairs, as the canonical runs
  sigma: 0.02       # noise_stdev of the OpenAI ES starter code
  lr: 0.01          # Adam step size of the OpenAI ES starter code
  step: adam
  weight_decay: 0.005  # L2 coefficient of the OpenAI ES starter code
workers:
  num: 399          # 399 training workers + 1 evaluation worker = 400 CPUs (the autoscaler adds nodes)
noise:
  size: 250000000   # 1 GB, as in the OpenAI work
eval:
  episodes: 2       # the paper plays θ_t twice per iteration on one CPU
  num_cpus: 1.0
stop:
  generations: null
  frames: null
  time_s: 18000     # 5 hours
  eval_return: null
