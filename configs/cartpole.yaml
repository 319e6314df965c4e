# CartPole-v1 with Canonical ES (paper Algorithm 2). Solves (eval return >= 475) in well under a minute on 2 cores.
name: cartpole
seed: 0
env:
  id: CartPole-v1
  max_episode_steps: 500
policy:
  hidden: [16]
optimizer:
  name: canonical
  lam: 40
  mu: 10
  sigma: 0.1
noise:
  size: 10000000
eval:
  episodes: 5
stop:
  generations: 200
  time_s: 60
  eval_return: 475
