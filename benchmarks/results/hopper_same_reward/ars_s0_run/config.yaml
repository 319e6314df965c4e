name: hopper_ars
seed: 0
env:
  id: Hopper-v5
  preprocessing: paper
  max_episode_steps: 1000
  frame_skip: null
  noop_max: 30
  sticky_actions: 0.0
  reset: snapshot
  power_on_seed: null
  reward_shift: 1.0
  imports: []
  make: null
  kwargs: {}
policy:
  name: linear
  hidden:
  - 32
  - 32
  activation: tanh
  backend: numpy
  init_std: 0.05
  reference_size: 128
  reference_prob: 0.01
  fast: true
  obs_norm: true
  obs_norm_prob: 1.0
  box_action: clip
  action_noise: 0.0
  kwargs: {}
optimizer:
  name: ars
  lam: 16
  top: 4
  lr: 0.01
  sigma: 0.025
  version: v2
  batch_size: 32
workers:
  num: 2
  chunk_size: null
  timeout_s: null
  episode_retries: 3
  lockstep: 1
  dispatch: auto
  require_identical_numerics: true
noise:
  source: table
  size: 10000000
  seed: null
eval:
  episodes: 0
  num_cpus: 1.0
  every: 1
checkpoint:
  every: 20
  keep: 3
  mark_frames: 1000000000
  mark_time_s: 7200.0
stop:
  generations: null
  frames: null
  time_s: 600.0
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
