name: cartpole
seed: 0
env:
  id: CartPole-v1
  preprocessing: paper
  max_episode_steps: 500
  frame_skip: null
  noop_max: 30
  sticky_actions: 0.0
  reset: snapshot
  power_on_seed: null
  reward_shift: 0.0
  imports: []
  make: null
  kwargs: {}
policy:
  name: auto
  hidden:
  - 16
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
  lam: 40
  mu: 10
  sigma: 0.1
  lr: 1.0
  csa: false
  noise: full
  rank: 1
workers:
  num: null
  chunk_size: null
  timeout_s: null
  episode_retries: 3
  lockstep: 1
  require_identical_numerics: true
noise:
  size: 10000000
  seed: null
eval:
  episodes: 5
  num_cpus: 1.0
  every: 1
checkpoint:
  every: 10
  keep: 3
  mark_frames: 1000000000
  mark_time_s: 7200.0
stop:
  generations: 200
  frames: null
  time_s: 60.0
  eval_return: 475.0
objective:
  function: null
  dim: null
  theta0: 0.0
  kwargs: {}
run:
  max_restarts: 2
ray:
  runtime_env: {}
