"""The other side of the README's HalfCheetah comparison: EvoTorch's PGPE with ClipUp, a linear
policy and observation normalisation on HalfCheetah-v5 for a wall-clock budget, then its final
center's return, mean of 5 episodes. EvoTorch comes with es_ray's test extra.

    python docs/evotorch_halfcheetah.py 600 evotorch_halfcheetah.json [SEED]

The seed goes to torch only: EvoTorch's Ray actors draw their own episodes' starts, so two runs
with the same seed still differ.

The hyperparameters are es_ray's configs/mujoco/halfcheetah.yaml (EvoTorch's rl_clipup.py
values for linear policies, popsize 40).
"""

import json
import sys
import time

import gymnasium as gym
import numpy as np
import torch
from evotorch.algorithms import PGPE
from evotorch.neuroevolution import GymNE

budget = float(sys.argv[1]) if len(sys.argv) > 1 else 600.0
out = sys.argv[2] if len(sys.argv) > 2 else "evotorch_halfcheetah.json"
torch.manual_seed(int(sys.argv[3]) if len(sys.argv) > 3 else 0)
problem = GymNE(
    env="HalfCheetah-v5", network="Linear(obs_length, act_length)", observation_normalization=True, num_actors=2
)
searcher = PGPE(
    problem,
    popsize=40,
    center_learning_rate=0.1125,
    stdev_learning_rate=0.1,
    stdev_max_change=0.2,
    optimizer="clipup",
    optimizer_config={"max_speed": 0.15, "momentum": 0.9},
    radius_init=2.25,
)
t0, rows = time.time(), []
while time.time() - t0 < budget:
    searcher.step()
    rows.append(
        {
            "generation": searcher.step_count,
            "time_s": time.time() - t0,
            "steps": int(searcher.status.get("total_interaction_count", 0)),
            "pop_best": float(searcher.status["pop_best_eval"]),
            "mean_eval": float(searcher.status["mean_eval"]),
        }
    )
    print(rows[-1], flush=True)
policy = problem.to_policy(searcher.status["center"])  # with its observation normaliser and action clip
env = gym.make("HalfCheetah-v5")
returns = []
for k in range(5):
    obs, _ = env.reset(seed=1000 + k)
    total, done = 0.0, False
    while not done:
        with torch.no_grad():
            action = policy(torch.as_tensor(obs, dtype=torch.float32)).numpy()
        obs, reward, terminated, truncated, _ = env.step(action)
        total, done = total + float(reward), terminated or truncated
    returns.append(total)
print("final center: returns", [round(r, 1) for r in returns], "mean", round(float(np.mean(returns)), 1))
with open(out, "w") as f:
    json.dump({"rows": rows, "final_returns": returns, "final_mean": float(np.mean(returns))}, f)
problem.kill_actors()
