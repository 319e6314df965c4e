# Frostbite on a laptop (2 cores) with the Deep GA (Such et al. 2017), the game where their GA
# beat ES the most (4,536 against 370 in 1 billion frames): the paper's σ = 0.002 and network,
# scaled down to a population of 40 with the top 5 as parents and the top 3 re-evaluated on 3
# episodes each, 2,000-step episodes, one hour. Not measured for learning on this machine.
name: frostbite_ga
seed: 0
env:
  id: ALE/Frostbite-v5
  preprocessing: paper
  max_episode_steps: 2000
policy:
  name: nature
optimizer:
  name: ga
  lam: 40
  truncation: 5
  sigma: 0.002
  validate: 3
  validation_episodes: 3
workers:
  num: 2
noise:
  size: 50000000
eval:
  episodes: 2
  every: 5       # θ_t every 5th generation: on 2 cores evaluation would take ~9 % of the CPU
  num_cpus: 0.0
stop:
  generations: null
  time_s: 3600
  eval_return: null
