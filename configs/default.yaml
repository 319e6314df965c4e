# es_ray default job: every key with its default value. `python -m es_ray.run` runs this file.
# CartPole-v1 with Canonical ES; finishes in well under a minute on a laptop.
name: default            # run name, prefix of the run directory runs/<name>-<timestamp>
seed: 0                  # seeds θ_0, the noise table, noise indices and every episode
env:
  id: CartPole-v1        # any gymnasium id; ALE/<Game>-v5 gets the Atari pipeline named below
  preprocessing: paper   # Atari only: paper (the published code's wrappers: RGB max, luma, 84×110 crop,
                         #   FIRE at reset and on life change) | gymnasium (gymnasium's AtariPreprocessing)
  max_episode_steps: 500 # cap on agent steps per episode (paper: 25000 on Atari)
  frame_skip: null       # Atari only; null = the paper's choice (4, or 3 for SpaceInvaders)
  noop_max: 30           # Atari only: up to this many random no-ops at reset
  sticky_actions: 0.0    # Atari only: repeat_action_probability (0 = deterministic emulator; > 0 needs reset: reload)
  reset: snapshot        # Atari only: snapshot (every episode restores the emulator state saved after one ROM
                         #   load) | reload (the ROM loaded again, seeded, every episode: runs saved before 0.3)
  power_on_seed: null    # Atari, reset snapshot: the seed of that one ROM load; null = derived from seed
  reward_shift: 0.0      # subtracted from every step's reward of training episodes (ARS's survival-bonus shift)
  imports: []            # modules imported first, in every process (e.g. a package that registers its gymnasium ids)
  make: null             # package.module:function returning a gymnasium.Env (then env.id only names it)
  kwargs: {}             # keyword arguments for env.make, or for gymnasium.make(env.id)
policy:
  name: auto             # auto | mlp | linear | nature (auto: nature for pixel observations, mlp otherwise)
  hidden: [32, 32]       # mlp: hidden layer sizes
  activation: tanh       # mlp: tanh | relu | elu
  backend: numpy         # mlp computed by: numpy (workers import no torch) | torch (torch.nn layers, as es_ray 0.2)
  init_std: 0.05         # nature: weights drawn from N(0, init_std), as in the paper
  reference_size: 128    # nature: states in the virtual-batch-norm reference batch
  reference_prob: 0.01   # nature: chance to keep each state seen while playing randomly
  fast: true             # fast paths: fused VBN forward, a leaner Atari step (tested equal)
  obs_norm: null         # mlp: normalise observations by running moments (null: on for Box observations and actions)
  obs_norm_prob: 0.01    # mlp: chance that a training step's observation enters the moments
  box_action: clip       # mlp, linear on Box actions: clip (outputs clipped to the bounds) | tanh (squashed)
  action_noise: 0.0      # mlp, linear on Box actions: std of Gaussian noise on training actions (never in evaluation)
  kwargs: {}             # a torch.nn.Module policy: keyword arguments of MyNet(observation_space, action_space, **kwargs)
optimizer:               # name picks a strategy (es_ray/registry.py); the other keys are its own parameters
  name: canonical        # canonical (paper Algorithm 2) | openai (paper Algorithm 1)
  lam: 50                # λ, offspring per generation (>= 2)
  mu: 10                 # μ, parents recombined with log weights (1 <= μ <= λ)
  sigma: 0.1             # σ, mutation step size (> 0)
  lr: 1.0                # factor on σ·Σ w ε (the paper: 1)
  csa: false             # cumulative step-size adaptation of σ (the paper: off)
  noise: full            # full: ε is d numbers of the noise table (the paper) | lowrank: A·Bᵀ/√r per weight matrix
  rank: 1                # noise lowrank: r, the rank of every weight matrix's perturbation
# name: openai takes these keys instead (a key a strategy does not take is an error):
#   lam: 50              # λ, offspring per generation (even: λ/2 mirrored pairs)
#   sigma: 0.1           # σ, mutation step size (> 0)
#   lr: 0.01             # step size of the step rule (the starter: 0.01)
#   step: adam           # step rule: adam | sgd (with momentum)
#   momentum: 0.9        # sgd: momentum in [0, 1)
#   weight_decay: 0.005  # c in −g + c·θ, the quantity the step rule minimises (the starter's l2coeff);
#                        #   only its ratio to g counts (Adam ignores scale), so with
#                        #   divide_by_sigma: true the decay is σ times weaker than the starter's
#   divide_by_sigma: true  # g = Σ r_i ε_i / (λσ) as in the paper's Algorithm 1; false: Σ r_i ε_i / λ as
#                        #   in the OpenAI starter code (es.py), which configs/paper/*_openai.yaml use
#   batch_size: 32       # noise slices stacked per matrix product when summing g
#   noise: full          # as canonical's: full | lowrank
#   rank: 1
workers:
  num: null              # training workers; null = one per CPU minus one for evaluation
  chunk_size: null       # offspring per request; null = decreasing, ceil(left / (4 · workers)) (few requests, single ones last); lockstep: max(K, ceil(λ / workers))
  timeout_s: null        # a request unanswered this long: restart its worker, hand it out again
  stall_s: 60.0          # a worker or node dispatcher holding work that answers no heartbeat this long: restarted, its offspring handed out again; a generation with nobody to play it this long ends the run
  episode_retries: 3     # an episode whose environment raises is retried this often, then the run stops
  lockstep: 1            # K: a worker plays K training episodes at once, one batched forward (needs optimizer.noise: lowrank)
  dispatch: auto         # who deals offspring: direct (the driver, a request each chunk) | per_node (a dispatcher per 16 workers on each node, the driver sends it batches) | relayed (per_node, the batches going through relays of dispatchers_per_relay dispatchers each) | auto (per_node from 32 workers, relayed from 48 dispatchers)
  dispatchers_per_relay: 16  # with dispatch: relayed: the node dispatchers each relay deals to
  require_identical_numerics: true  # stop when workers' numeric fingerprints differ (θ would depend on placement); false: warn, go on
  theta: driver          # driver (it puts θ_t each generation) | node (each node's dispatcher holds θ, moved by the driver's step plan; canonical, openai, ars)
noise:
  source: table          # table (slices of one shared table) | counter (ε made from (seed, index), no table)
  size: 250000000        # float32 entries in the shared noise table (250M = 1 GB; with source: table)
  seed: null             # null = derived from the run seed
eval:
  episodes: 2            # episodes of θ_t played by the evaluation worker each generation
  num_cpus: 1.0          # CPUs reserved for the evaluation worker (0: it shares the training CPUs)
  every: 1               # evaluate θ_t every this many generations (the paper: 1); the others log eval_return NaN
checkpoint:
  every: 10              # checkpoint every this many generations (and always at the end)
  keep: 3                # keep the newest this many (marked ones always stay); null = keep all
  mark_frames: 1000000000  # the paper's early ("1 hour") mark: a checkpoint at 1 billion frames ...
  mark_time_s: 7200.0    # ... or at 2 hours of wall time, whichever comes first
stop:                    # the run stops at the first condition met; null = no limit
  generations: 100       # generations
  frames: null           # training frames (emulator frames on Atari, agent steps elsewhere)
  time_s: null           # seconds of wall time
  eval_return: 475.0     # mean evaluation return of θ_t
objective:               # a black-box function to maximise instead of an environment and a policy
  function: null         # package.module:function or an es_ray.objectives name (sphere, rastrigin): fitness(params, seed) -> float
  dim: null              # length of the parameter vector (null: the length of theta0's .npy file)
  theta0: 0.0            # where the search starts: one number for every coordinate, or a .npy file
  kwargs: {}             # keyword arguments passed to the function on every call
llm:                     # a language model to fine-tune on a text task instead of an environment
  model: null            # a Hugging Face causal LM: a save_pretrained directory or a hub id (needs the [llm] extra)
  task: countdown        # the text task (es_ray.registry.TASKS: countdown), or package.module:Class
  task_kwargs: {}        # keyword arguments of the task's class
  problems: 8            # problems a candidate's episode completes: its return is their mean reward
  max_new_tokens: 32     # greedy decoding stops after this many tokens or at the end-of-text token
run:
  max_restarts: 2        # the driver actor's process dies (SIGKILL, OOM, its node lost): restart it from the newest checkpoint this often
  tensorboard: null      # TensorBoard scalars beside metrics.jsonl: true, false, or null = when tensorboardX (the [analysis] extra) is installed
tracking:                # experiment trackers beside metrics.jsonl (the [tracking] extra)
  mlflow:
    uri: null            # MLflow tracking URI (http://host:5000, a directory, sqlite:///mlflow.db); null: no MLflow
    experiment: es_ray   # the MLflow experiment the run goes under (made if missing)
  wandb:
    project: null        # Weights & Biases project; null: no W&B
    mode: online         # online (to the W&B server; WANDB_API_KEY) | offline (files only: wandb sync them later)
ray:
  runtime_env: {}        # Ray's runtime_env for the job (working_dir, py_modules, pip, env_vars): your code on every node
