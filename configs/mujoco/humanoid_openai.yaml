# Humanoid-v5 with the OpenAI ES starter's settings (openai/evolution-strategies-starter,
# configurations/humanoid.json), for a cluster: σ 0.02, Adam with step size 0.01, l2coeff
# 0.005 on the starter's g (Σ r ε / λ, divide_by_sigma: false), an MLP 256-256 tanh with
# continuous outputs, action noise 0.01 in training, observation statistics from 1 % of steps.
# The starter's batch is at least 10,000 episodes and 100,000 steps per generation; es_ray's
# is a fixed λ = 10,000 episodes (5,000 mirrored pairs). Salimans et al. (2017) report 3D
# humanoid walking in 10 minutes on 1,440 CPUs.
name: humanoid_openai
seed: 0
env:
  id: Humanoid-v5
  max_episode_steps: 1000
policy:
  name: mlp
  hidden: [256, 256]
  activation: tanh
  box_action: clip
  action_noise: 0.01
  obs_norm: true
  obs_norm_prob: 0.01
optimizer:
  name: openai
  lam: 10000
  sigma: 0.02
  lr: 0.01
  step: adam
  weight_decay: 0.005
  divide_by_sigma: false
noise:
  size: 250000000       # the starter's table: 250 M floats (1 GB), one copy per node
workers:
  num: null             # one per CPU of the cluster, minus the evaluation worker
eval:
  episodes: 5
stop:
  generations: null
  time_s: 3600
  eval_return: null
checkpoint:
  every: 10
