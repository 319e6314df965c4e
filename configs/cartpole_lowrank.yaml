# CartPole-v1 with Canonical ES under low-rank noise (rank 1 per weight matrix, EGGROLL) and
# lockstep workers playing 10 episodes at once (docs: Low-rank lockstep). As cartpole.yaml
# otherwise. The MLP is tiny, so lockstep is here to show the path, not to save time.
name: cartpole_lowrank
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
  noise: lowrank
  rank: 1
workers:
  lockstep: 10
noise:
  size: 10000000
eval:
  episodes: 5
stop:
  generations: 200
  time_s: 60
  eval_return: 475
