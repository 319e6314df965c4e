"""What a run leaves on disk and how it stops: the run directory (`rundir`), checkpoints
(`checkpoint`), forks (`fork`), budgets (`budget`), TensorBoard scalars (`tensorboard`) and
finding θ in a run or checkpoint (`policy_source`). No Ray here."""
