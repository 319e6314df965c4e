name: pong
seed: 0
env:
  id: ALE/Pong-v5
  preprocessing: paper
  max_episode_steps: 2000
  frame_skip: null
  noop_max: 30
  sticky_actions: 0.0
  reset: snapshot
  power_on_seed: 2260449828
  reward_shift: 0.0
  imports: []
  make: null
  kwargs: {}
policy:
  name: nature
  hidden:
  - 32
  - 32
  activation: tanh
  backend: numpy
  init_std: 0.05
  reference_size: 128
  reference_prob: 0.01
  fast: true
  obs_norm: null
  obs_norm_prob: 0.01
  box_action: clip
  action_noise: 0.0
  kwargs: {}
optimizer:
  name: canonical
  lam: 20
  mu: 5
  sigma: 0.01
  lr: 1.0
  csa: false
  noise: full
  rank: 1
workers:
  num: 2
  chunk_size: null
  timeout_s: null
  episode_retries: 3
  lockstep: 1
  require_identical_numerics: true
noise:
  size: 50000000
  seed: null
eval:
  episodes: 2
  num_cpus: 0.0
  every: 5
checkpoint:
  every: 10
  keep: 3
  mark_frames: 1000000000
  mark_time_s: 7200.0
stop:
  generations: null
  frames: null
  time_s: 3600.0
  eval_return: null
objective:
  function: null
  dim: null
  theta0: 0.0
  kwargs: {}
run:
  max_restarts: 2
ray:
  runtime_env: {}
