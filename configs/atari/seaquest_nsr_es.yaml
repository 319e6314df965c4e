# Seaquest on a laptop (2 cores) with NSR-ES (Conti et al. 2018): the game where the paper's
# Canonical ES gets stuck (its runs surface for air, or never learn to), beside
# configs/atari/seaquest.yaml. The same network, preprocessing, episode cap, noise table and
# hour as that config; Conti et al.'s σ 0.02 and Adam 0.01 (the OpenAI ES step), a
# meta-population of 5, novelty from the 10 nearest, behaviour the final 128 bytes of RAM.
name: seaquest_nsr_es
seed: 0
env:
  id: ALE/Seaquest-v5
  preprocessing: paper
  max_episode_steps: 2000
policy:
  name: nature
optimizer:
  name: nsr_es
  lam: 20
  sigma: 0.02
  lr: 0.01
  meta_population: 5
  k: 10
  behaviour: ram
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
