# Qbert, openai: the paper's setting for a 400-CPU cluster (Chrabaszcz et al. 2018, Sec. 4):
# λ = 798 on 399 training workers + 1 evaluation worker, 25k-step episodes, 30 random no-ops,
# 10 hours of wall time (the paper's "5 hours": each of its 400 CPUs played 2 offspring), with a
# marked checkpoint at 2 hours or 1 billion frames, whichever comes first (its "1 hour").
name: qbert_openai
seed: 0
env:
  id: ALE/Qbert-v5
  preprocessing: paper   # the published code's Atari wrappers (docs: Atari)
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
  weight_decay: 0.005  # l2coeff of the OpenAI ES starter code ...
  divide_by_sigma: false  # ... with the starter's g = Σ r ε / λ, so the decay balances g as there
workers:
  num: 399          # 399 training workers + 1 evaluation worker = 400 CPUs (the autoscaler adds nodes)
noise:
  size: 250000000   # 1 GB, as in the OpenAI work
eval:
  episodes: 2       # the paper plays θ_t twice per iteration on one CPU
  num_cpus: 1.0
checkpoint:
  mark_time_s: 7200        # 2 hours, the paper's "1 hour" solution ...
  mark_frames: 1000000000  # ... or 1 billion training frames, whichever comes first
stop:
  generations: null
  frames: null
  time_s: 36000     # 10 hours on 400 CPUs, the paper's "5 hours"
  eval_return: null
