"""The schema: every section of a run's config as a frozen dataclass, every key with its
default, its one-line doc and its constraint (`key`, es_ray.config.keys). `configs/default.yaml`
lists them all; the config reference is generated from these classes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from es_ray.config.keys import Each, OneOf, Range, key, key_dict, key_list, section
from es_ray.registry import STRATEGIES

# Allowed values written once: the keys' checks, their documentation and the code that reads them.
RESETS = ("snapshot", "reload")
ACTIVATIONS = ("tanh", "relu", "elu")
BACKENDS = ("numpy", "torch")
DISPATCHERS_PER_RELAY = 16  # workers.dispatchers_per_relay's default
DISPATCH = ("auto", "direct", "per_node", "relayed")  # workers.dispatch (es_ray.runtime.pool.dispatch_mode)
NOISE_SOURCES = ("table", "counter")  # noise.source (es_ray.optimizers.noise, es_ray.optimizers.counter_noise)
THETA_HOMES = ("driver", "node")  # workers.theta (es_ray.optimizers.replica, es_ray.runtime.node_dispatch)
BOX_ACTIONS = ("clip", "tanh")
WANDB_MODES = ("online", "offline")  # tracking.wandb.mode (wandb.init's mode)
AT_LEAST_1_OR_NULL = Range(1, allowed="an integer >= 1, or null")
PROBABILITY = Range(0, 1, open_low=True, allowed="a probability in (0, 1]")
NO_LIMIT_OR_POSITIVE = Range(
    0, open_low=True, allowed="a positive number, or null for no limit", problem="{} is not positive"
)


@dataclass(frozen=True)
class EnvConfig:
    id: str = key("CartPole-v1", "any gymnasium id; ALE/<Game>-v5 gets an Atari pipeline (preprocessing)")
    preprocessing: str = key(
        "paper", "Atari only: paper (the published code's wrappers) | gymnasium (AtariPreprocessing)"
    )
    max_episode_steps: int = key(
        500, "cap on agent steps per episode (paper: 25,000 on Atari)", Range(1, allowed="an integer >= 1")
    )
    frame_skip: int | None = key(
        None, "Atari only; None = paper's choice (4, or 3 for SpaceInvaders)", AT_LEAST_1_OR_NULL
    )
    noop_max: int = key(
        30,
        "Atari only: up to this many random no-ops at reset",
        Range(0, allowed="an integer >= 0", problem="{} is negative"),
    )
    sticky_actions: float = key(
        0.0,
        "Atari only: repeat_action_probability (> 0 needs reset: reload)",
        Range(0, 1, allowed="a probability in [0, 1]"),
    )
    reset: str = key(
        "snapshot",
        "Atari only: snapshot (every episode restores the emulator state saved after one ROM load) | reload (the "
        "ROM loaded again, seeded, at every episode: runs saved before es_ray 0.3)",
        OneOf(RESETS),
    )
    power_on_seed: int | None = key(None, "Atari, reset snapshot: the seed of that one ROM load; null: from seed")
    reward_shift: float = key(
        0.0, "subtracted from every step's reward of training episodes (ARS's survival-bonus shift); not in evaluation"
    )
    imports: list[str] = key_list([], "modules imported first, in every process (they register gymnasium ids)")
    make: str | None = key(None, "package.module:function returning a gymnasium.Env (then env.id only names it)")
    kwargs: dict[str, Any] = key_dict({}, "keyword arguments for env.make, or for gymnasium.make(env.id)")


@dataclass(frozen=True)
class PolicyConfig:
    name: str = key("auto", "auto, or a name in es_ray.registry.POLICIES (auto: nature for pixel envs, mlp otherwise)")
    hidden: list[int] = key_list(
        [32, 32], "mlp hidden layer sizes", Each(Range(1), allowed="a list of positive integers")
    )
    activation: str = key(
        "tanh", "mlp activation: tanh | relu | elu", OneOf(ACTIVATIONS, "unknown activation {!r}", ", ")
    )
    backend: str = key(
        "numpy",
        "mlp computed by: numpy (faster at batch 1; workers import no torch) | torch (torch.nn layers, as es_ray 0.2; "
        "outputs differ in the last bits, so a run saved by 0.2 resumes with it)",
        OneOf(BACKENDS),
    )
    init_std: float = key(
        0.05,
        "nature: weights drawn from N(0, init_std), as in the paper",
        Range(0, open_low=True, allowed="a number > 0", problem="{} is not positive"),
    )
    reference_size: int = key(
        128, "nature: states in the virtual-batch-norm reference batch", Range(2, allowed="an integer >= 2")
    )
    reference_prob: float = key(0.01, "nature: chance to keep each state seen while playing randomly", PROBABILITY)
    fast: bool = key(True, "fast paths: fused VBN forward, a leaner Atari step (tested equal)")
    obs_norm: bool | None = key(
        None, "mlp: normalise observations by running moments; null: on for Box obs and actions"
    )
    obs_norm_prob: float = key(0.01, "mlp: chance that a training step's observation enters the moments", PROBABILITY)
    box_action: str = key(
        "clip", "mlp, linear on Box actions: clip (outputs clipped to the bounds) | tanh (squashed)", OneOf(BOX_ACTIONS)
    )
    action_noise: float = key(
        0.0,
        "mlp, linear on Box actions: std of Gaussian noise on training actions",
        Range(0, allowed="a number >= 0", problem="{} is negative"),
    )
    kwargs: dict[str, Any] = key_dict(
        {}, "a torch.nn.Module policy: keyword arguments of MyNet(observation_space, action_space, **kwargs)"
    )


@dataclass(frozen=True)
class ObjectiveConfig:
    function: str | None = key(
        None,
        "package.module:function or an es_ray.objectives name: fitness(params, seed) -> float to maximise; "
        "set, the run has no environment",
    )
    dim: int | None = key(None, "length of the parameter vector (null: the length of theta0's .npy file)")
    theta0: float | str = key(0.0, "where the search starts: a number for every coordinate, or a .npy file")
    kwargs: dict[str, Any] = key_dict({}, "keyword arguments passed to the function on every call")


@dataclass(frozen=True)
class LLMConfig:
    model: str | None = key(
        None,
        "a Hugging Face causal language model (a local save_pretrained directory, or a hub id) to fine-tune "
        "on llm.task; set, the run has no environment (needs the [llm] extra)",
    )
    task: str = key("countdown", "the text task: an es_ray.registry.TASKS name or package.module:Class")
    task_kwargs: dict[str, Any] = key_dict({}, "keyword arguments of the task's class (countdown: count, low, high, …)")
    problems: int = key(
        8,
        "problems a candidate's episode completes: its return is their mean reward",
        Range(1, allowed="an integer >= 1"),
    )
    max_new_tokens: int = key(
        32,
        "greedy decoding stops after this many tokens or at the end-of-text token",
        Range(1, allowed="an integer >= 1"),
    )


@dataclass(frozen=True)
class RunConfig:
    max_restarts: int = key(
        2,
        "the driver actor's process dies: restart it from the newest checkpoint this often",
        Range(0, allowed="an integer >= 0", problem="{} is negative"),
    )
    tensorboard: bool | None = key(
        None,
        "TensorBoard scalars beside metrics.jsonl: true, false, or null = when tensorboardX "
        "(the [analysis] extra) is installed",
    )


@dataclass(frozen=True)
class MLflowConfig:
    uri: str | None = key(
        None,
        "MLflow tracking URI (http://host:5000, a directory, sqlite:///mlflow.db); null: no MLflow. "
        "One MLflow run per es_ray run (a resumed run continues it): the config as params, one "
        "metrics point per generation (step = generation), θ and evaluations as artifacts",
    )
    experiment: str = key("es_ray", "the MLflow experiment the run goes under (made if missing)")


@dataclass(frozen=True)
class WandbConfig:
    project: str | None = key(
        None,
        "Weights & Biases project; null: no W&B. One W&B run per es_ray run (a resumed run continues "
        "it), its files under <run dir>/wandb: the config, one history row per generation, θ",
    )
    mode: str = key(
        "online",
        "online (to the W&B server; WANDB_API_KEY) | offline (files only: `wandb sync` them later)",
        OneOf(WANDB_MODES),
    )


@dataclass(frozen=True)
class TrackingConfig:
    mlflow: MLflowConfig = section(MLflowConfig, "MLflow")
    wandb: WandbConfig = section(WandbConfig, "Weights & Biases")


@dataclass(frozen=True)
class RayConfig:
    runtime_env: dict[str, Any] = key_dict(
        {}, "Ray's runtime_env for the job (working_dir, py_modules, pip, env_vars): your code on every node"
    )


@dataclass(frozen=True)
class OptimizerConfig:
    """`name` picks a registered strategy (es_ray.registry.STRATEGIES); the other keys of the
    `optimizer:` section are that strategy's own `Params`, read as `config.optimizer.params.<key>`."""

    name: str = "canonical"
    params: Any = None  # the strategy's Params; None: its defaults

    def __post_init__(self):
        if self.params is None:
            object.__setattr__(self, "params", STRATEGIES.get(self.name).Params())

    @property
    def strategy(self) -> type:
        """The registered strategy class that `name` picks; what it supports it declares
        (ESOptimizer.lowrank_noise, theta_on_node, sets_obs_norm)."""
        return STRATEGIES.get(self.name)

    @property
    def lowrank_rank(self) -> int | None:
        """r where the strategy reads low-rank noise (optimizer.noise: lowrank); None: full rank."""
        if self.strategy.lowrank_noise and self.params.noise == "lowrank":
            return self.params.rank
        return None

    @property
    def obs_norm(self) -> bool | None:
        """Whether the strategy's way of playing normalises observations (ARS's version, where
        it declares sets_obs_norm); None: the strategy leaves it to policy.obs_norm."""
        return bool(self.params.obs_norm) if self.strategy.sets_obs_norm else None


@dataclass(frozen=True)
class WorkersConfig:
    num: int | None = key(
        None,
        "training workers; None = one per CPU minus one for evaluation",
        Range(1, allowed="an integer >= 1, or null for one per CPU", problem="{} workers"),
    )
    chunk_size: int | None = key(
        None,
        "per request; None = decreasing (dealing.chunk_sizes), or a worker's share in lockstep",
        AT_LEAST_1_OR_NULL,
    )
    timeout_s: float | None = key(
        None,
        "a request unanswered this long: restart its worker, hand out again",
        Range(0, open_low=True, allowed="a number > 0, or null"),
    )
    stall_s: float = key(
        60.0,
        "a worker or node dispatcher that holds work and answers no heartbeat this long is stuck: it is "
        "restarted and its offspring handed out again; a generation whose offspring have had no worker "
        "this long ends the run with one error line",
        Range(0, open_low=True, allowed="a number > 0 (seconds)"),
    )
    episode_retries: int = key(
        3,
        "an episode whose environment raises is retried this often, then the run stops",
        Range(0, allowed="an integer >= 0"),
    )
    lockstep: int = key(
        1,
        "K: each worker plays K training episodes at once (needs optimizer.noise: lowrank)",
        Range(1, allowed="an integer >= 1", problem="{} is below 1"),
    )
    dispatch: str = key(
        "auto",
        "who deals offspring to workers: direct (the driver, one request each chunk) | per_node "
        "(a dispatcher on each node, the driver sends it batches) | relayed (per_node, the driver sending "
        "its batches to relays that each deal to workers.dispatchers_per_relay dispatchers) | auto "
        "(per_node from 32 workers, relayed from 48 node dispatchers)",
        OneOf(DISPATCH),
    )
    dispatchers_per_relay: int = key(
        DISPATCHERS_PER_RELAY,
        "with workers.dispatch: relayed (or auto from 48 dispatchers): the node dispatchers each relay deals to",
        Range(2, allowed="an integer >= 2", problem="{} is below 2"),
    )
    require_identical_numerics: bool = key(
        True, "stop when workers' numeric fingerprints differ (θ would depend on placement); false: warn, go on"
    )
    theta: str = key(
        "driver",
        "where θ_t comes from: driver (it puts θ_t each generation, each node fetches it) | node (each node "
        "dispatcher holds θ and the strategy's state and applies the driver's step plan, a few numbers per "
        "offspring: θ is never sent; canonical, openai, ars; dealt per_node)",
        OneOf(THETA_HOMES),
    )


@dataclass(frozen=True)
class NoiseConfig:
    source: str = key(
        "table",
        "where ε comes from: table (slices of one shared table, the paper's) | counter (made on demand "
        "from (seed, offspring index), layer by layer: no table, θ of any size)",
        OneOf(NOISE_SOURCES),
    )
    size: int = key(
        250_000_000,
        "float32 entries in the shared noise table (1 GB; with source: table)",
        Range(1000, allowed="an integer >= 1000", problem="{} entries is too small"),
    )
    seed: int | None = key(None, "None = derived from the run seed")


@dataclass(frozen=True)
class EvalConfig:
    episodes: int = key(
        2,
        "episodes of θ_t played by the evaluation worker",
        Range(0, allowed="an integer >= 0", problem="{} is negative"),
    )
    num_cpus: float = key(
        1.0,
        "CPUs reserved for the evaluation worker (0 shares the training CPUs)",
        Range(0, allowed="a number >= 0", problem="{} is negative"),
    )
    every: int = key(
        1,
        "evaluate θ_t in generations 0, every, 2·every, … (the paper: every generation)",
        Range(1, allowed="an integer >= 1", problem="{} is below 1"),
    )


@dataclass(frozen=True)
class CheckpointConfig:
    every: int | None = key(10, "checkpoint every this many generations (and always at the end)", AT_LEAST_1_OR_NULL)
    keep: int | None = key(
        3,
        "keep the newest this many (marked ones are always kept); None = all",
        Range(1, allowed="an integer >= 1, or null for all"),
    )
    mark_frames: int | None = key(
        1_000_000_000,
        'the paper\'s early mark ("1 hour"): 1 billion frames ...',
        Range(0, open_low=True, allowed="an integer > 0, or null"),
    )
    mark_time_s: float | None = key(
        7200.0,
        "... or 2 hours of wall time, whichever comes first",
        Range(0, open_low=True, allowed="a number > 0, or null"),
    )


@dataclass(frozen=True)
class StopConfig:
    generations: int | None = key(100, "stop after this many generations", NO_LIMIT_OR_POSITIVE)
    frames: int | None = key(None, "stop after this many training frames", NO_LIMIT_OR_POSITIVE)
    time_s: float | None = key(None, "stop after this many seconds of wall time", NO_LIMIT_OR_POSITIVE)
    eval_return: float | None = key(475.0, "stop once the evaluation return reaches this")


@dataclass(frozen=True)
class Config:
    name: str = key("default", "run name, prefix of the run directory")
    seed: int = key(0, "seeds θ_0, the noise table, noise indices and episode seeds")
    env: EnvConfig = section(EnvConfig, "the environment: a gymnasium id and, for Atari, its pipeline")
    policy: PolicyConfig = section(PolicyConfig, "the network that maps observations to actions")
    optimizer: OptimizerConfig = section(OptimizerConfig, "the strategy (`name`) and its own parameters")
    workers: WorkersConfig = section(
        WorkersConfig, "the training workers: how many, how offspring are handed out, faults"
    )
    noise: NoiseConfig = section(NoiseConfig, "the shared noise table")
    eval: EvalConfig = section(EvalConfig, "the evaluation worker, which plays θ_t itself")
    checkpoint: CheckpointConfig = section(
        CheckpointConfig, "checkpoints: how often, how many kept, the paper's '1 hour' mark"
    )
    stop: StopConfig = section(StopConfig, "when the run stops (the first condition met)")
    objective: ObjectiveConfig = section(
        ObjectiveConfig, "a black-box function to maximise instead of an environment and a policy"
    )
    llm: LLMConfig = section(LLMConfig, "a language model to fine-tune on a text task instead of an environment")
    run: RunConfig = section(RunConfig, "how a run outlives its own driver")
    tracking: TrackingConfig = section(
        TrackingConfig, "experiment trackers beside metrics.jsonl (the [tracking] extra): MLflow, W&B"
    )
    ray: RayConfig = section(RayConfig, "what es_ray hands to Ray when it starts or joins it")
