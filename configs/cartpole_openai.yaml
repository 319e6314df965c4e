# CartPole-v1 with OpenAI ES (paper Algorithm 1: mirrored sampling, centered ranks, Adam).
name: cartpole_openai
seed: 0
env:
  id: CartPole-v1
  max_episode_steps: 500
policy:
  hidden: [16]
optimizer:
  name: openai
  lam: 40
  sigma: 0.1
  lr: 0.05
  weight_decay: 0.005
noise:
  size: 10000000
eval:
  episodes: 5
stop:
  generations: 200
  time_s: 60
  eval_return: 475
