"""Run configuration: YAML files loaded into frozen, typed dataclasses.

Every key has a default here; `configs/default.yaml` lists them all. Loading checks
types and ranges and raises `ConfigError(key, problem, allowed)` so that the CLI can
print one line, `error: <key>: <problem> (allowed: <allowed>)`, and exit with status 2
before any Ray work starts.
"""

from __future__ import annotations

import dataclasses
import types
import typing
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from es_ray.errors import ConfigError
from es_ray.extras import require
from es_ray.registry import (
    ATARI_PIPELINES,
    OBJECTIVES,
    POLICIES,
    RUN_KINDS,
    STRATEGIES,
    TASKS,
    plugin_search_path,
    runtime_env_paths,
)
from es_ray.seeding import POWER_ON, episode_seed

__all__ = [
    "Config",
    "ConfigError",
    "load_config",
    "build_config",
    "config_from_dict",
    "to_dict",
    "dump_yaml",
    "describe",
    "describe_strategy",
]


@dataclass(frozen=True)
class Range:
    """A number's allowed range, checked when the key is not null: at least `low` (more than it,
    with `open_low`), at most `high`; a bad value is the error line `<key>: <problem> (allowed:
    <allowed>)`, `problem` formatted with the value."""

    low: float | None = None
    high: float | None = None
    open_low: bool = False
    allowed: str = ""
    problem: str = "{}"

    def holds(self, value) -> bool:
        if self.low is not None and (value <= self.low if self.open_low else value < self.low):
            return False
        return self.high is None or value <= self.high


@dataclass(frozen=True)
class OneOf:
    """A string key's allowed values, written once: the check and the error line's allowed part
    (`a | b`) come from `choices`."""

    choices: tuple[str, ...]
    problem: str = "{!r}"
    separator: str = " | "

    @property
    def allowed(self) -> str:
        return self.separator.join(self.choices)

    def holds(self, value) -> bool:
        return value in self.choices


@dataclass(frozen=True)
class Each:
    """Every item of a list key within `range`."""

    range: Range
    allowed: str = ""
    problem: str = "{}"

    def holds(self, value) -> bool:
        return all(self.range.holds(v) for v in value)


def key(default: Any, doc: str, check: Range | OneOf | Each | None = None) -> Any:
    """A config key: its default, the one line that documents it (the config reference in the
    documentation is generated from these; see `describe`) and the constraint its value must
    meet (`check`), declared here beside it and checked for every key alike (`check_keys`)."""
    return field(default=default, metadata={"doc": doc, "check": check})


# Allowed values written once: the keys' checks, their documentation and the code that reads them.
RESETS = ("snapshot", "reload")
ACTIVATIONS = ("tanh", "relu", "elu")
BACKENDS = ("numpy", "torch")
DISPATCHERS_PER_RELAY = 16  # workers.dispatchers_per_relay's default
DISPATCH = ("auto", "direct", "per_node", "relayed")  # workers.dispatch (es_ray.runtime.pool.dispatch_mode)
NOISE_SOURCES = ("table", "counter")  # noise.source (es_ray.optimizers.noise, es_ray.optimizers.counter_noise)
THETA_HOMES = ("driver", "node")  # workers.theta (es_ray.optimizers.replica, es_ray.runtime.node_dispatch)
BOX_ACTIONS = ("clip", "tanh")
AT_LEAST_1_OR_NULL = Range(1, allowed="an integer >= 1, or null")
PROBABILITY = Range(0, 1, open_low=True, allowed="a probability in (0, 1]")
NO_LIMIT_OR_POSITIVE = Range(
    0, open_low=True, allowed="a positive number, or null for no limit", problem="{} is not positive"
)


def key_list(default: list, doc: str, check: Each | None = None) -> Any:
    """A key whose default is a list (a fresh copy for each config)."""
    return field(default_factory=lambda: list(default), metadata={"doc": doc, "check": check})


def key_dict(default: dict, doc: str) -> Any:
    """A key whose default is a mapping (a fresh copy for each config)."""
    return field(default_factory=lambda: dict(default), metadata={"doc": doc})


def section(cls: type, doc: str) -> Any:
    return field(default_factory=cls, metadata={"doc": doc})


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
    ray: RayConfig = section(RayConfig, "what es_ray hands to Ray when it starts or joins it")


# ----------------------------------------------------------------------------- parsing
def _describe(tp: Any) -> str:
    args = typing.get_args(tp)
    if isinstance(tp, types.UnionType) and not _is_optional(tp):
        return " or ".join(_describe(a) for a in args)
    if _is_optional(tp):
        inner = [a for a in args if a is not type(None)][0]
        return f"{_describe(inner)} or null"
    if typing.get_origin(tp) is list:
        return "a list of " + {int: "integers", float: "numbers", str: "strings", bool: "true or false"}[args[0]]
    if typing.get_origin(tp) is dict:
        return "a mapping"
    return {int: "an integer", float: "a number", bool: "true or false", str: "a string"}[tp]


def _is_optional(tp: Any) -> bool:
    return isinstance(tp, types.UnionType) and type(None) in typing.get_args(tp)


def _coerce(key: str, value: Any, tp: Any) -> Any:
    if _is_optional(tp):
        if value is None:
            return None
        tp = [a for a in typing.get_args(tp) if a is not type(None)][0]
    if isinstance(tp, types.UnionType):  # e.g. float | str: the first type the value is
        for option in typing.get_args(tp):
            try:
                return _coerce(key, value, option)
            except ConfigError:
                continue
        raise ConfigError(key, f"wrong type {type(value).__name__} ({value!r})", _describe(tp))
    if typing.get_origin(tp) is list:
        if not isinstance(value, list):
            raise ConfigError(key, f"expected a list, got {value!r}", _describe(tp))
        return [_coerce(f"{key}[{i}]", v, typing.get_args(tp)[0]) for i, v in enumerate(value)]
    if typing.get_origin(tp) is dict:
        if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
            raise ConfigError(key, f"expected a mapping of names, got {value!r}", _describe(tp))
        return dict(value)
    ok = {
        bool: isinstance(value, bool),
        int: isinstance(value, int) and not isinstance(value, bool),
        float: isinstance(value, (int, float)) and not isinstance(value, bool),
        str: isinstance(value, str),
    }[tp]
    if not ok:
        raise ConfigError(key, f"wrong type {type(value).__name__} ({value!r})", _describe(tp))
    return float(value) if tp is float else value


def _build_optimizer(data: Any, prefix: str) -> OptimizerConfig:
    """The strategy named by `name`, then its Params from the other keys: a key it does not
    take is an error that lists the keys it does take."""
    if not isinstance(data, dict):
        raise ConfigError(prefix.rstrip("."), "expected a mapping", "a YAML mapping of keys")
    name = _coerce(f"{prefix}name", data.get("name", OptimizerConfig.name), str)
    strategy = STRATEGIES.get(name)
    keys = [f.name for f in dataclasses.fields(strategy.Params)]
    for key in data:
        if key != "name" and key not in keys:
            raise ConfigError(f"{prefix}{key}", f"not a parameter of {name}", "name, " + ", ".join(keys))
    params = _build(strategy.Params, {k: v for k, v in data.items() if k != "name"}, prefix)
    params.check()
    return OptimizerConfig(name, params)


def _build(cls: type, data: Any, prefix: str) -> Any:
    if cls is OptimizerConfig:
        return _build_optimizer(data, prefix)
    if not isinstance(data, dict):
        raise ConfigError(prefix.rstrip(".") or "<file>", "expected a mapping", "a YAML mapping of keys")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key in data:
        if key not in names:
            raise ConfigError(f"{prefix}{key}", "unknown key", ", ".join(names))
    kwargs = {}
    for name in names:
        if name not in data:
            continue
        tp = hints[name]
        if dataclasses.is_dataclass(tp):
            kwargs[name] = _build(tp, data[name], f"{prefix}{name}.")
        else:
            kwargs[name] = _coerce(f"{prefix}{name}", data[name], tp)
    return cls(**kwargs)


def _set_dotted(data: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    node, cls = data, Config
    for i, part in enumerate(parts):
        if cls is OptimizerConfig:  # the strategy's keys: checked once the strategy is known
            if i != len(parts) - 1:
                raise ConfigError(".".join(parts[: i + 1]), "is a value, not a section", "a key without sub-keys")
            node[part] = value
            return
        names = {f.name: f for f in dataclasses.fields(cls)}
        if part not in names:
            raise ConfigError(".".join(parts[: i + 1]), "unknown key", ", ".join(names))
        tp = typing.get_type_hints(cls)[part]
        if i == len(parts) - 1:
            if dataclasses.is_dataclass(tp):
                raise ConfigError(
                    key,
                    "is a section, not a value",
                    "one of its keys, e.g. " + f"{key}.{dataclasses.fields(tp)[0].name}",
                )
            node[part] = value
        else:
            if not dataclasses.is_dataclass(tp):
                raise ConfigError(".".join(parts[: i + 1]), "is a value, not a section", "a key without sub-keys")
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(".".join(parts[: i + 1]), "expected a mapping", "a YAML mapping of keys")
            cls = tp


def parse_override(text: str) -> tuple[str, Any]:
    """`KEY=VALUE` with VALUE read as YAML (so 0.01, true, null, [64, 64] work)."""
    if "=" not in text:
        raise ConfigError(text, "override is not KEY=VALUE", "--set section.key=value")
    key, raw = text.split("=", 1)
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        value = raw
    return key.strip(), value


def upgrade_saved(data: dict) -> dict:
    """A run's saved config (config.yaml of a run or checkpoint) as today's schema reads it.
    Written before `env.preprocessing` existed, an Atari run played what is now `gymnasium`;
    before `env.reset`, what is now `reload`; before `policy.backend`, the MLP was computed by
    torch (`torch`); and
    its optimizer section lists every key of the one flat schema of then, of which the strategy
    used its own only, so the others are dropped."""
    env, optimizer = data.get("env"), data.get("optimizer")
    policy = data.setdefault("policy", {})
    if isinstance(policy, dict) and "backend" not in policy:  # written by es_ray 0.2: torch.nn layers
        policy["backend"] = "torch"
    atari = isinstance(env, dict) and str(env.get("id", "")).startswith("ALE/")
    if atari and "preprocessing" not in env:
        env["preprocessing"] = "gymnasium"
    if atari and "reset" not in env:  # written before env.reset existed: every episode reloaded the ROM
        env["reset"] = "reload"
    if isinstance(optimizer, dict) and optimizer.get("name", OptimizerConfig.name) in STRATEGIES:
        takes = {f.name for f in dataclasses.fields(STRATEGIES.get(optimizer.get("name", OptimizerConfig.name)).Params)}
        for key in [k for k in optimizer if k != "name" and k not in takes]:
            del optimizer[key]
    return data


def load_config(
    path: str | Path | None, overrides: list[str] = (), saved: bool = False, notes: list[str] | None = None
) -> Config:
    """Read a YAML file (None: all defaults), apply `KEY=VALUE` overrides, validate. `saved`: the
    file is a run's own config.yaml, maybe written by an older es_ray (see `upgrade_saved`).
    An override that switches `optimizer.name` drops the file's optimizer keys that the new
    strategy does not take, and says so in one line appended to `notes` (a warning when None)."""
    data: Any = {}
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ConfigError("--config", f"no such file {str(p)!r}", "a path to a YAML file")
        try:
            data = yaml.safe_load(p.read_text()) or {}
        except yaml.YAMLError as exc:
            line = getattr(getattr(exc, "problem_mark", None), "line", None)
            where = f" at line {line + 1}" if line is not None else ""
            raise ConfigError("--config", f"cannot parse {str(p)!r}{where}", "valid YAML") from None
    if not isinstance(data, dict):
        raise ConfigError("--config", f"{path} does not hold a mapping", "a YAML mapping of keys")
    return build_config(data, overrides, saved, notes)


def build_config(data: dict, overrides: list[str] = (), saved: bool = False, notes: list[str] | None = None) -> Config:
    """`load_config` for a mapping already read (changed in place: copy it first to keep it).
    Plug-ins that reach the cluster only through ray.runtime_env are imported from its local
    folders (es_ray.registry.plugin_search_path)."""
    with plugin_search_path(_runtime_env_paths(data, overrides)):
        if saved:
            upgrade_saved(data)
        in_file = data.get("optimizer") if isinstance(data.get("optimizer"), dict) else {}
        in_file = dict(in_file)
        apply_overrides(data, overrides)
        note = _drop_keys_of_switched_strategy(data, in_file, overrides)
        if note and notes is not None:
            notes.append(note)
        elif note:
            warnings.warn(note, stacklevel=2)
        config = resolved(_build(Config, data, ""))
        validate(config)
    return config


def resolved(config: Config) -> Config:
    """The keys a config leaves null whose value follows from others, filled in (and then saved
    with the run, so that a resume or a fork reads them as they were): an Atari run that resets
    from a snapshot gets `env.power_on_seed` from `seed`; a strategy whose Params say what the
    observation normalisation must be (ARS's version) sets `policy.obs_norm`."""
    env, policy = config.env, config.policy
    if env.id.startswith("ALE/") and env.reset == "snapshot" and env.power_on_seed is None:
        env = dataclasses.replace(env, power_on_seed=episode_seed(config.seed, POWER_ON, 0, 0))
    wanted = config.optimizer.obs_norm
    if wanted is not None and policy.obs_norm is None:
        policy = dataclasses.replace(policy, obs_norm=wanted)
    if env is config.env and policy is config.policy:
        return config
    return dataclasses.replace(config, env=env, policy=policy)


def _runtime_env_paths(data: dict, overrides: list[str]) -> list[str]:
    """The local folders of the runtime_env in the file and of one given as an override."""
    section = data.get("ray") if isinstance(data.get("ray"), dict) else {}
    envs = [section.get("runtime_env")]
    envs += [value for key, value in map(parse_override, overrides) if key == "ray.runtime_env"]
    return [path for env in envs for path in runtime_env_paths(env)]


def _drop_keys_of_switched_strategy(data: dict, in_file: dict, overrides: list[str]) -> str | None:
    """When the overrides name another strategy than the file, the file's optimizer keys that
    it does not take go (a key it does not take given on the command line stays an error);
    returns the line that lists them, or None."""
    optimizer = data.get("optimizer")
    if not isinstance(optimizer, dict):
        return None
    old = in_file.get("name", OptimizerConfig.name)
    new = optimizer.get("name", OptimizerConfig.name)
    if new == old or not isinstance(new, str) or new not in STRATEGIES:
        return None
    takes = {f.name for f in dataclasses.fields(STRATEGIES.get(new).Params)}
    on_command_line = {parse_override(text)[0].removeprefix("optimizer.") for text in overrides}
    dropped = [k for k in in_file if k != "name" and k not in takes and k not in on_command_line]
    for key in dropped:
        del optimizer[key]
    if not dropped:
        return None
    keys = ", ".join(f"optimizer.{k}" for k in dropped)
    return f"optimizer.name is {new} (the file says {old}): dropped the file's {keys}, which {new} does not take"


def apply_overrides(data: dict, overrides: list[str]) -> None:
    """`KEY=VALUE` overrides into a config's raw mapping, each key checked against the schema."""
    for text in overrides:
        key, value = parse_override(text)
        _set_dotted(data, key, value)


def config_from_dict(data: dict, saved: bool = False) -> Config:
    """`build_config(data, saved=saved)`: a mapping with no overrides (the same path, plug-in search
    path included)."""
    return build_config(data, saved=saved)


def _check(ok: bool, key: str, problem: str, allowed: str) -> None:
    if not ok:
        raise ConfigError(key, problem, allowed)


def check_keys(section: Any, prefix: str = "") -> None:
    """Every key's declared constraint (`key(..., check=...)`), section by section; a null value
    is the type's to allow (an `int | None` key), not the constraint's."""
    for f in dataclasses.fields(section):
        value = getattr(section, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, OptimizerConfig):
            check_keys(value, f"{prefix}{f.name}.")
            continue
        check = f.metadata.get("check")
        if check is not None and value is not None and not check.holds(value):
            raise ConfigError(f"{prefix}{f.name}", check.problem.format(value), check.allowed)


def noise_seed(config: Config) -> int:
    """The seed of a run's noise: its table's, or its counters' key."""
    return config.seed if config.noise.seed is None else config.noise.seed


def run_kind_name(config: Config) -> str:
    """The name of the run kind (es_ray.registry.RUN_KINDS) that claims `config` by its key
    (`claimed_by`: objective.function, llm.model), or of the default kind (an environment) where
    none does; claimed by two kinds, a ConfigError naming both keys."""
    kinds = {name: RUN_KINDS.get(name) for name in RUN_KINDS.names()}
    claimed = [name for name, kind in kinds.items() if kind.claimed_by is not None and kind.claims(config)]
    if len(claimed) > 1:
        keys = [kinds[name].claimed_by for name in claimed]
        raise ConfigError(
            keys[-1],
            f"set together with {', '.join(keys[:-1])}",
            "one of " + ", ".join(keys) + " (a run plays one thing)",
        )
    return claimed[0] if claimed else next(name for name, kind in kinds.items() if kind.claimed_by is None)


def validate(c: Config) -> None:
    """The strategy's own checks, every key's declared constraint, then what relates keys."""
    c.optimizer.params.check()  # the strategy's own checks (also run when its section is read)
    check_keys(c)
    w, e, p, o = c.workers, c.env, c.policy, c.objective
    lowrank = [n for n in STRATEGIES.names() if STRATEGIES.get(n).lowrank_noise]
    _check(
        w.lockstep == 1 or c.optimizer.lowrank_rank is not None,
        "workers.lockstep",
        f"K = {w.lockstep} slots share θ_t's weights, which needs optimizer.noise: lowrank "
        f"(strategy {c.optimizer.name}, noise {'lowrank' if c.optimizer.lowrank_rank else 'full'})",
        f"1, or K >= 2 with optimizer.noise: lowrank ({', '.join(lowrank)})",
    )
    _check(
        w.dispatchers_per_relay == DISPATCHERS_PER_RELAY or w.dispatch in ("relayed", "auto"),
        "workers.dispatchers_per_relay",
        f"{w.dispatchers_per_relay} with workers.dispatch: {w.dispatch}, which deals through no relays",
        f"{DISPATCHERS_PER_RELAY} (the default), or workers.dispatch: relayed or auto",
    )
    if w.theta == "node":
        _check(
            c.optimizer.strategy.theta_on_node,
            "workers.theta",
            f"node with strategy {c.optimizer.name}, whose step is not one weighted sum of perturbations",
            "driver, or node with a strategy that declares theta_on_node: "
            + ", ".join(n for n in STRATEGIES.names() if STRATEGIES.get(n).theta_on_node),
        )
        _check(
            w.dispatch != "direct",
            "workers.theta",
            "node with workers.dispatch: direct (θ_t is held by the node dispatchers)",
            "node with workers.dispatch: per_node, relayed or auto, or workers.theta: driver",
        )
        _check(
            w.lockstep == 1,
            "workers.theta",
            f"node with workers.lockstep: {w.lockstep} (not supported together)",
            "node with workers.lockstep: 1, or workers.theta: driver",
        )
    ATARI_PIPELINES.check(e.preprocessing)
    _check(
        e.sticky_actions == 0 or e.reset == "reload" or not e.id.startswith("ALE/"),
        "env.sticky_actions",
        f"{e.sticky_actions} with env.reset: snapshot, which restores ALE's random state every episode "
        "(the sticky actions would repeat)",
        "0 with env.reset: snapshot, or env.reset: reload",
    )
    wanted = c.optimizer.obs_norm
    if wanted is not None:
        _check(
            p.obs_norm is None or p.obs_norm == wanted,
            "policy.obs_norm",
            f"{p.obs_norm}, but optimizer {c.optimizer.name} version {c.optimizer.params.version} plays "
            + ("normalised" if wanted else "raw")
            + " observations",
            f"{str(wanted).lower()} or null with that version",
        )
    kind = run_kind_name(c)  # one run kind claims the config, or none (es_ray.play.kinds)
    if kind == "llm":  # the keys of the section that claimed the run
        TASKS.check(c.llm.task)
    if p.name != "auto":
        POLICIES.check(p.name)  # a registered name, an installed one, or a plug-in's import path
    if kind == "objective":
        OBJECTIVES.check(o.function)
        _check(o.dim is None or o.dim >= 1, "objective.dim", f"{o.dim}", "an integer >= 1")
        if isinstance(o.theta0, str):
            _check(
                Path(o.theta0).is_file(), "objective.theta0", f"no such file {o.theta0!r}", "a number or a .npy file"
            )
        else:
            _check(o.dim is not None, "objective.dim", "is not set", "the length of the parameter vector")
    if c.run.tensorboard:
        require("analysis", "run.tensorboard", "true (TensorBoard scalars)")
    s = c.stop
    _check(
        any(getattr(s, k) is not None for k in ("generations", "frames", "time_s", "eval_return")),
        "stop",
        "no stop condition is set",
        "at least one of generations, frames, time_s, eval_return",
    )


def to_dict(config: Config) -> dict:
    """Plain dicts of plain values, the optimizer section flat: {name, <its parameters>}."""
    data = dataclasses.asdict(config)
    data["optimizer"] = {"name": config.optimizer.name, **dataclasses.asdict(config.optimizer.params)}
    return data


def dump_yaml(config: Config) -> str:
    return yaml.safe_dump(to_dict(config), sort_keys=False)


# ----------------------------------------------------------------------------- documentation
@dataclass(frozen=True)
class KeyDoc:
    """One config key as the reference documents it."""

    key: str  # dotted, e.g. env.max_episode_steps
    type: str  # as an error message says it, e.g. "an integer or null"
    default: str  # as YAML writes it
    doc: str


def _yaml_value(value: Any) -> str:
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()


def describe(cls: type = Config, prefix: str = "") -> list[KeyDoc]:
    """Every key of the schema, section by section, from the dataclasses themselves (so the
    reference cannot drift from the code); `optimizer` lists its `name` only, as each strategy
    documents its own keys (`describe_strategy`)."""
    rows = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp, key_name = hints[f.name], f"{prefix}{f.name}"
        if tp is OptimizerConfig:
            doc = "the strategy: " + ", ".join(STRATEGIES.names()) + "; its own keys beside it (below)"
            rows.append(KeyDoc(f"{key_name}.name", "a string", OptimizerConfig.name, doc))
        elif dataclasses.is_dataclass(tp):
            rows.extend(describe(tp, f"{key_name}."))
        else:
            default = f.default_factory() if f.default is dataclasses.MISSING else f.default
            rows.append(KeyDoc(key_name, _describe(tp), _yaml_value(default), f.metadata.get("doc", "")))
    return rows


def describe_strategy(name: str) -> list[KeyDoc]:
    """The keys of strategy `name` (its `Params`), as `optimizer.<key>`."""
    params = STRATEGIES.get(name).Params
    hints = typing.get_type_hints(params)
    return [
        KeyDoc(f"optimizer.{f.name}", _describe(hints[f.name]), _yaml_value(f.default), f.metadata.get("doc", ""))
        for f in dataclasses.fields(params)
    ]


def section_docs() -> dict[str, str]:
    """The one-line description of each section of the config."""
    return {
        f.name: f.metadata["doc"]
        for f in dataclasses.fields(Config)
        if "doc" in f.metadata and f.name not in ("name", "seed")
    }
