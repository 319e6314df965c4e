# Breakout from pixels on a laptop (2 cores): Canonical ES with the paper's network, σ and
# preprocessing, scaled down: λ 20 / μ 5 (the paper's μ/λ ≈ 1/16 is 50/798; log weights need
# μ ≥ a few), a 2,000-step episode cap instead of 25,000 so one generation takes seconds,
# and the evaluation worker sharing the two training CPUs (eval.num_cpus 0).
name: breakout
seed: 0
env:
  id: ALE/Breakout-v5
  preprocessing: paper   # the published code's Atari wrappers (docs: Atari)
  max_episode_steps: 2000
policy:
  name: nature
optimizer:
  name: canonical
  lam: 20
  mu: 5
  sigma: 0.01
  lr: 1.0
workers:
  num: 2
noise:
  size: 50000000
eval:
  episodes: 2
  every: 5       # θ_t every 5th generation: on 2 cores evaluation would take ~9 % of the CPU
  num_cpus: 0.0
stop:
  generations: null
  time_s: 3600
  eval_return: null
