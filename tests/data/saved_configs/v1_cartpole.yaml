name: cartpole
seed: 0
env:
  id: CartPole-v1
  max_episode_steps: 500
  frame_skip: null
  noop_max: 30
  sticky_actions: 0.0
policy:
  name: auto
  hidden:
  - 16
  activation: tanh
  init_std: 0.05
  reference_size: 128
  reference_prob: 0.01
  fast: true
optimizer:
  name: canonical
  lam: 40
  mu: 10
  sigma: 0.1
  lr: 1.0
  csa: false
  step: adam
  momentum: 0.9
  weight_decay: 0.005
  batch_size: 32
workers:
  num: null
  chunk_size: null
  timeout_s: null
  episode_retries: 3
noise:
  size: 10000000
  seed: null
eval:
  episodes: 5
  num_cpus: 1.0
checkpoint:
  every: 10
  keep: 3
  mark_frames: 1000000000
  mark_time_s: 3600.0
stop:
  generations: 200
  frames: null
  time_s: 60.0
  eval_return: 475.0
