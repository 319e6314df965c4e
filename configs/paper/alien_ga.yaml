# Alien, Deep GA: Such et al. (2017)'s Atari setting (uber-research's ga_atari_config.json) on the
# cluster of this directory's ES configs: a population of 1,000, the top T = 20 as parents,
# mutation power σ = 0.002, the top 10 re-evaluated on 30 episodes each to pick the elite (those
# episodes count in the frame budget), 1 billion frames (the paper's "GA 1B" column). The network
# is es_ray's Nature network with ELU and virtual batch norm, the one the ES configs use; Such et
# al. used the same DQN layers with ReLU and no batch norm.
name: alien_ga
seed: 0
env:
  id: ALE/Alien-v5
  preprocessing: paper   # the published code's Atari wrappers (docs: Atari)
  max_episode_steps: 25000
  noop_max: 30
policy:
  name: nature
  init_std: 0.05
  reference_size: 128
  reference_prob: 0.01
optimizer:
  name: ga
  lam: 1000                 # the paper's population size N
  truncation: 20            # T
  sigma: 0.002              # the mutation power
  validate: 10              # elite candidates: the top 10 (the old elite in place of the 10th)
  validation_episodes: 30   # each played 30 more episodes
workers:
  num: 399          # 399 training workers + 1 evaluation worker = 400 CPUs (the autoscaler adds nodes)
noise:
  size: 250000000   # 1 GB, as in the OpenAI work
eval:
  episodes: 2
  num_cpus: 1.0
stop:
  generations: null
  frames: 1000000000   # 1 billion frames, validation episodes included
  time_s: null
  eval_return: null
