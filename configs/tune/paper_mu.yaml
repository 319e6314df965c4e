# The paper's sweep over the parent population μ at λ = 798 (Chrabaszcz et al. 2018, Fig. 5):
# Canonical ES with μ ∈ {10, 20, 50, 100, 200, 400}, 3 runs each, on a 400-CPU cluster.
#   python -m es_ray.tune --config configs/tune/paper_mu.yaml --out runs/paper_mu --address auto
# Each trial reserves its 400 CPUs; pick the game with --set env.id=ALE/<Game>-v5.
sweep:
  base: ../paper/qbert_canonical.yaml    # relative to this file
  grid:
    optimizer.mu: [10, 20, 50, 100, 200, 400]
  samples: 3
