# Ant-v5 on a laptop: PGPE with ClipUp and a linear policy on normalised observations, with the
# ClipUp paper's Walker2d/Humanoid step sizes (EvoTorch's rl_clipup.py), 40 offspring a
# generation, 10 minutes. Not tuned here: only HalfCheetah's result is measured (docs: Continuous control).
name: ant
seed: 0
env:
  id: Ant-v5
  max_episode_steps: 1000
policy:
  name: linear
  obs_norm: true
  obs_norm_prob: 0.01
optimizer:
  name: pgpe
  lam: 40
  radius_init: 0.225
  lr: 0.01125
  max_speed: 0.015
  lr_sigma: 0.1
  sigma_max_change: 0.2
noise:
  size: 10000000
workers:
  num: 2
eval:
  episodes: 0           # the 2 cores train; evaluate the final θ with es_ray.evaluate
stop:
  generations: null
  time_s: 600
  eval_return: null
checkpoint:
  every: 20
