"""`python -m es_ray.bench [--quick] [--json FILE] [--parts LETTERS]`: throughput, driver cost
and memory, one module a part (plain_limit a, generations b, driver_cost c, memory d,
atari_step e, references f, mujoco g, lockstep h, startup s, atari_reset r, dealing k,
node_memory m, language l; `__main__` runs them).

    s. the start: `python -m es_ray.run` with configs/default.yaml (CartPole, the 1 GB noise
       table) in a fresh process, 5 times — when each part of its start was ready, seconds
       after the command started (configured, Ray up, driver constructing, its policy, the
       noise table, the workers), its first generation's row, its stop line and its exit;


    a. the plain limit: one process, one thread, Pong with the paper's preprocessing and the
       Nature+VBN network at batch 1, no Ray — frames/s with the library path (gymnasium
       wrappers, torch modules) and with es_ray's fast paths (the ones workers use);
    b. es_ray itself: full ES generations on Pong on all cores — training frames/s per core,
       and b / a;
    c. the driver: one update (tell) at d ≈ 1.7M, λ = 798 for every strategy with the bytes of
       the search state it puts per generation, and the
       dispatch-and-collect cost per offspring with a null environment at λ = 10,000;
    d. memory: the noise table (1 GB) and N workers — resident memory per worker process and
       for the node, with the table counted once (PSS / USS from /proc);
    f. sep-CMA-ES and SNES against pycma (CMA_diagonal=True) and EvoTorch's SNES: function
       evaluations to 1e-8 on 20-D sphere and ellipsoid (the reference table of docs: Strategies);
    e. the Atari step alone (no network), Pong, random actions, resets not counted: ms per
       agent step of both pipelines (env.preprocessing paper | gymnasium), library wrappers and
       fast step, measured in turns (each combination once per round, median of the rounds).

    g. continuous control: HalfCheetah-v5, the linear policy on normalised observations — env
       steps/s of a plain loop (one process, the same env and policy, no Ray), alone and one per
       core side by side, against steps/s per core of PGPE generations on all cores and on one
       worker, in turns (3 rounds); the median ratios to the loop alone and to the loops side
       by side.

    b, g and h also say where the machine's CPU time went over the measured generations
    (`es_ray.runtime.cpu_usage`: training and evaluation workers, driver, Ray's processes, the rest, idle, steal).

    h. low-rank lockstep: Pong, on all cores, in turns with the plain loop: the
       full-rank path and low-rank lockstep (r = 1, K slots per worker), both with the
       evaluation worker sharing the cores and evaluating every 5th generation — training
       frames/s per core, their ratio, the ratio of the full-rank path to the plain loop, and
       where a lockstep step's time goes (emulator, shared forward, corrections, VBN).

    r. Atari resets: full ES generations on all cores with `env.reset: reload` and
       `snapshot` in turns (3 rounds, the order alternating), on Pong and on Breakout, the
       paper's 25,000-step cap — training frames/s per core and the ratio of the medians.

    k. the dealing itself (es_ray.bench.dealing, no Ray): scheduling efficiency (bound /
       zero-cost makespan) of es_ray's dealer on the recorded episode times (late and early
       Pong, Qbert, HalfCheetah) at W = 64, 128, 400 and 1,440, λ = 2W and 798, direct and per
       node, beside two chunks in flight a worker (the dealing before greedy) and greedy list
       scheduling; medians of 9 draws.

    m. a node's memory (es_ray.bench.node_memory): the peak over a whole run (start-up,
       generations, a checkpoint each) of every process's USS plus the object store's
       resident bytes, the sphere with d = 1,000 and d = 30M (114 MiB), Canonical ES, on 1 and
       2 workers, θ on the driver and on the node, counter noise and the noise table; what
       the large θ adds, in θ's, beside the ideal (2 + W θ, one more for θ on the node).

    l. language models (es_ray.bench.language): ES tokens/s of whole generations (2 workers, full
       rank and low-rank lockstep) against one plain batched `generate` of as many prompts and
       tokens on the same cores, at GPT-2 shapes of 25M and 124M parameters; workers' peak PSS.

`--quick` shrinks every part (it is CI's smoke test); its numbers are not the targets.
"""

PARTS = "sfeabdghrckml"  # in the order they run (python -m es_ray.bench --parts)
