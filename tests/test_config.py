"""Configuration loading, overrides, and the one-line errors of bad input."""

import subprocess
import sys
from pathlib import Path

import pytest

from es_ray.config import Config, ConfigError, load_config, to_dict

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.unit
def test_default_yaml_lists_every_key_with_its_default():
    """Every key of every section, in its own section, with the default value and a comment."""
    import yaml

    text = (ROOT / "configs/default.yaml").read_text()
    data = yaml.safe_load(text)
    defaults = to_dict(Config())  # the optimizer section flat: name and the default strategy's parameters
    assert list(data) == list(defaults), "top-level keys and sections differ from Config"
    for name, value in defaults.items():
        if isinstance(value, dict):
            assert isinstance(data[name], dict) and list(data[name]) == list(value), (
                f"section {name}: {list(data[name])}"
            )
            for key, default in value.items():
                assert data[name][key] == default, f"{name}.{key}: {data[name][key]!r} is not the default {default!r}"
        else:
            assert data[name] == value, f"{name}: {data[name]!r} is not the default {value!r}"
    assert load_config(ROOT / "configs/default.yaml") == Config()
    for line in text.splitlines():
        if ":" in line and not line.lstrip().startswith("#") and not line.rstrip().endswith(":"):
            assert "#" in line, f"no comment on {line!r}"


SHIPPED = sorted(
    str(p.relative_to(ROOT / "configs")) for p in (ROOT / "configs").rglob("*.yaml") if p.parent.name != "tune"
)


def _leaves(data: dict, prefix: str = ""):
    for key, value in data.items():
        if isinstance(value, dict) and key not in ("kwargs", "runtime_env"):
            yield from _leaves(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


@pytest.mark.unit
@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_config_loads_validates_and_holds_what_its_file_says(name):
    """Each of configs/**.yaml loads and validates (its strategy's check included), and every
    value its file writes is the value the Config holds (a key read into the wrong place, or
    dropped, fails here)."""
    import yaml

    from es_ray.config import to_dict

    path = ROOT / "configs" / name
    written = yaml.safe_load(path.read_text())
    held = to_dict(load_config(path))
    for key, value in _leaves(written):
        got = held
        for part in key.split("."):
            got = got[part]
        if isinstance(value, float) or isinstance(got, float):
            assert got == pytest.approx(value), f"{name}: {key}"
        else:
            assert got == value, f"{name}: {key} is {got!r}, the file says {value!r}"


@pytest.mark.unit
def test_the_shipped_sweep_names_a_shipped_base_and_real_keys():
    import yaml

    from es_ray.config import to_dict

    sweep = yaml.safe_load((ROOT / "configs/tune/paper_mu.yaml").read_text())["sweep"]
    base = (ROOT / "configs/tune" / sweep["base"]).resolve()
    assert str(base.relative_to(ROOT / "configs")) in SHIPPED
    held = to_dict(load_config(base))
    for key, values in sweep["grid"].items():
        section, field = key.split(".")
        assert field in held[section] and values == sorted(values)
        for value in values:  # each grid point is a valid config
            assert to_dict(load_config(base, [f"{key}={value}"]))[section][field] == value


@pytest.mark.unit
def test_overrides_are_typed_yaml():
    c = load_config(
        None,
        [
            "optimizer.sigma=0.02",
            "policy.hidden=[8, 8]",
            "stop.eval_return=null",
            "optimizer.lam=10",
            "optimizer.csa=true",
        ],
    )
    assert c.optimizer.params.sigma == 0.02 and isinstance(c.optimizer.params.sigma, float)
    assert c.policy.hidden == [8, 8] and c.stop.eval_return is None
    assert c.optimizer.name == "canonical" and c.optimizer.params.csa is True
    c = load_config(None, ["optimizer.name=openai", "optimizer.lam=10", "optimizer.divide_by_sigma=false"])
    assert c.optimizer.name == "openai" and c.optimizer.params.divide_by_sigma is False and c.optimizer.params.lam == 10


@pytest.mark.unit
def test_each_strategy_takes_its_own_keys():
    """optimizer.name picks the strategy; a key it does not take is one error listing those it takes."""
    import dataclasses as dc

    from es_ray.registry import STRATEGIES

    with pytest.raises(ConfigError) as e:
        load_config(None, ["optimizer.name=openai", "optimizer.mu=4"])
    assert str(e.value) == (
        "optimizer.mu: not a parameter of openai (allowed: name, lam, sigma, lr, step, momentum, weight_decay, "
        "divide_by_sigma, batch_size, noise, rank)"
    )
    with pytest.raises(ConfigError, match="optimizer.step: not a parameter of canonical"):
        load_config(None, ["optimizer.step=sgd"])
    with pytest.raises(
        ConfigError,
        match="optimizer.step: unknown step rule 'rmsprop' "
        "\\(allowed: adam, sgd, clipup, or package.module:Attribute\\)",
    ):
        load_config(None, ["optimizer.name=openai", "optimizer.step=rmsprop"])
    for name in STRATEGIES.names():
        params = STRATEGIES.get(name).Params
        assert dc.is_dataclass(params) and params.__dataclass_params__.frozen
        for f in dc.fields(params):
            assert f.metadata.get("doc"), f"{name}.{f.name} has no one-line doc"
        c = load_config(None, [f"optimizer.name={name}"])
        assert c.optimizer.params == params() and load_config(None, [f"optimizer.name={name}"]) == c
        assert to_dict(c)["optimizer"] == {"name": name, **dc.asdict(params())}


@pytest.mark.unit
def test_int_accepted_where_float_expected():
    assert load_config(None, ["optimizer.sigma=1"]).optimizer.params.sigma == 1.0


@pytest.mark.unit
def test_error_names_key_and_allowed_values():
    with pytest.raises(ConfigError) as e:
        load_config(None, ["optimizer.mu=60"])
    assert str(e.value) == "optimizer.mu: μ = 60 is not in [1, λ = 50] (allowed: an integer in [1, 50])"


BAD_INPUTS = {
    "missing file": (["--config", "does/not/exist.yaml"], "--config"),
    "unparsable file": (["--config", "{bad}"], "--config"),
    "unknown key": (["--set", "optimizer.sigmaa=0.1"], "optimizer.sigmaa"),
    "unknown section": (["--set", "foo.bar=1"], "foo"),
    "wrong type": (["--set", "optimizer.lam=ten"], "optimizer.lam"),
    "sigma zero": (["--set", "optimizer.sigma=0"], "optimizer.sigma"),
    "sigma negative": (["--set", "optimizer.sigma=-0.1"], "optimizer.sigma"),
    "mu above lambda": (["--set", "optimizer.mu=51"], "optimizer.mu"),
    "lambda below 2": (["--set", "optimizer.lam=1", "--set", "optimizer.mu=1"], "optimizer.lam"),
    "odd lambda for openai": (["--set", "optimizer.name=openai", "--set", "optimizer.lam=51"], "optimizer.lam"),
    "negative workers": (["--set", "workers.num=-2"], "workers.num"),
    "unknown optimizer": (["--set", "optimizer.name=cma"], "optimizer.name"),
    "unknown env": (["--set", "env.id=NoSuchEnv-v9"], "env.id"),
    "no stop condition": (["--set", "stop.generations=null", "--set", "stop.eval_return=null"], "stop"),
    "bad override syntax": (["--set", "optimizer.sigma"], "optimizer.sigma"),
    "unknown flag": (["--frobnicate"], "unrecognized arguments"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_exits_2_with_one_error_line(case, tmp_path):
    args, needle = BAD_INPUTS[case]
    args = [str(tmp_path / "bad.yaml") if a == "{bad}" else a for a in args]
    (tmp_path / "bad.yaml").write_text("optimizer: [unclosed\n")
    proc = subprocess.run(
        [sys.executable, "-m", "es_ray.run", *args], cwd=tmp_path, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], proc.stderr
    assert "(allowed: " in lines[0] or "--help" in lines[0]
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert not (tmp_path / "runs").exists()  # nothing started, nothing written


@pytest.mark.parametrize("parts", ["gx", ""])
def test_bench_refuses_unknown_parts_before_measuring(parts, tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "es_ray.bench", "--parts", parts, "--json", str(tmp_path / "b.json")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    from es_ray.bench import PARTS

    assert len(lines) == 1 and lines[0].startswith("error: --parts") and PARTS in lines[0], proc.stderr
    assert proc.stdout == "" and not (tmp_path / "b.json").exists()


def test_out_dir_with_files_is_refused_and_kept(tmp_path):
    out = tmp_path / "old_run"
    out.mkdir()
    (out / "metrics.jsonl").write_text('{"generation": 0}\n')
    proc = subprocess.run(
        [sys.executable, "-m", "es_ray.run", "--config", str(ROOT / "configs/cartpole.yaml"), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and proc.stderr.startswith("error: --out:")
    assert (out / "metrics.jsonl").read_text() == '{"generation": 0}\n'


def test_help_lists_the_registered_names():
    from es_ray.registry import ATARI_PIPELINES, OBJECTIVES, POLICIES, STEP_RULES, STRATEGIES, TASKS

    out = subprocess.run(
        [sys.executable, "-m", "es_ray.run", "--help"], capture_output=True, text=True, timeout=60, cwd=ROOT
    ).stdout
    for registry in (STRATEGIES, STEP_RULES, POLICIES, OBJECTIVES, TASKS, ATARI_PIPELINES):
        assert f"{registry.key}" in " ".join(out.split()) and all(n in out for n in registry.names())


@pytest.mark.unit
def test_a_run_saved_by_an_older_es_ray_still_loads_as_it_ran(tmp_path):
    """Its config.yaml lists every key of the old flat optimizer schema and, on Atari, no
    env.preprocessing (it played what is now `gymnasium`)."""
    import yaml

    old = {
        "name": "pong",
        "seed": 0,
        "env": {
            "id": "ALE/Pong-v5",
            "max_episode_steps": 2000,
            "frame_skip": None,
            "noop_max": 30,
            "sticky_actions": 0.0,
        },
        "optimizer": {
            "name": "canonical",
            "lam": 20,
            "mu": 5,
            "sigma": 0.01,
            "lr": 1.0,
            "csa": False,
            "step": "adam",
            "momentum": 0.9,
            "weight_decay": 0.005,
            "batch_size": 32,
        },
    }
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(old))
    c = load_config(tmp_path / "config.yaml", saved=True)
    assert c.env.preprocessing == "gymnasium" and c.optimizer.name == "canonical" and c.optimizer.params.mu == 5
    with pytest.raises(ConfigError, match="not a parameter of canonical"):
        load_config(tmp_path / "config.yaml")  # as a user's config the same file is an error
    old["optimizer"].update(name="openai", lr=0.05)
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(old))
    c = load_config(tmp_path / "config.yaml", saved=True)
    assert c.optimizer.name == "openai" and c.optimizer.params.lr == 0.05 and c.optimizer.params.divide_by_sigma is True


@pytest.mark.unit
def test_driver_start_failure_says_why_in_one_line():
    """`python -m es_ray.run` reports a driver that could not start by Ray's reason, without the
    header and id fields of Ray's message; a constructor that raised by its own exception."""
    from es_ray.commands.train import actor_error_reason

    system = (
        "The actor died unexpectedly before finishing this task.\n\tclass_name: Driver\n\tactor_id: ab12\n\tpid: 3\n"
        "The actor is dead because its worker process has died. Worker exit type: SYSTEM_ERROR\n"
        "The actor never ran - it was cancelled before it started running."
    )
    reason = actor_error_reason(RuntimeError(system))
    assert reason.startswith("The actor is dead because its worker process has died") and "ab12" not in reason
    raised = (
        "The actor died because of an error raised in its creation task, ray::Driver.__init__() (pid=7)\n"
        '  File "training.py", line 60, in __init__\n'
        "NothingToResume: runs/x: no valid checkpoint to resume from"
    )
    assert actor_error_reason(RuntimeError(raised)) == "NothingToResume: runs/x: no valid checkpoint to resume from"


@pytest.mark.unit
def test_without_address_a_new_local_ray_is_started(monkeypatch):
    """No --address and no RAY_ADDRESS: a new Ray here, never the one that Ray's
    /tmp/ray/ray_current_cluster names (another run's, another user's); with either, a join."""
    import ray

    from es_ray.runtime.resources import Connection, connect_ray

    calls = []
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", lambda **kwargs: calls.append(kwargs))
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert connect_ray(None) == Connection(connected=True, joined=False)
    assert calls[-1]["address"] == "local"
    assert connect_ray("auto") == Connection(connected=True, joined=True) and calls[-1]["address"] == "auto"
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:6379")  # as `ray job submit` runs a driver
    assert connect_ray(None) == Connection(connected=True, joined=True) and calls[-1]["address"] is None
    monkeypatch.setattr(ray, "is_initialized", lambda: True)  # a Ray this process already holds
    assert connect_ray(None) == Connection(connected=False, joined=True)


@pytest.mark.unit
def test_bench_parts_read_their_configs():
    """The bench's parts build their configs from the repository's files (CI's smoke test
    runs them all; this catches a moved path at once)."""
    from es_ray.bench.common import pong_config
    from es_ray.bench.mujoco import _mujoco_config

    assert _mujoco_config([]).env.id == "HalfCheetah-v5"
    assert pong_config(["workers.num=1"]).env.id == "ALE/Pong-v5"


def test_switching_strategy_on_the_command_line_drops_the_files_keys_with_a_note(tmp_path):
    """--set optimizer.name=ga on a canonical file: the file's μ goes, with one note; a key of
    the old strategy given on the command line is still an error."""
    notes = []
    config = load_config(ROOT / "configs/cartpole.yaml", ["optimizer.name=ga"], notes=notes)
    assert config.optimizer.name == "ga" and config.optimizer.params.lam == 40 and config.optimizer.params.sigma == 0.1
    assert notes == [
        "optimizer.name is ga (the file says canonical): dropped the file's optimizer.mu, which ga does not take"
    ]
    same = []
    assert (
        load_config(ROOT / "configs/cartpole.yaml", ["optimizer.name=canonical"], notes=same).optimizer.params.mu == 10
    )
    assert same == []  # the file's own strategy: nothing dropped
    with pytest.raises(ConfigError, match=r"optimizer\.mu: not a parameter of ga"):
        load_config(ROOT / "configs/cartpole.yaml", ["optimizer.name=ga", "optimizer.mu=3"])
    with pytest.warns(UserWarning, match="dropped the file's optimizer.mu"):
        load_config(ROOT / "configs/cartpole.yaml", ["optimizer.name=ga"])  # no notes list: a warning
    proc = subprocess.run(
        [sys.executable, "-m", "es_ray.run", "--config", str(ROOT / "configs/cartpole.yaml")]
        + ["--set", "optimizer.name=openai", "--out", str(ROOT / "README.md")],  # refused after the note, before Ray
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and proc.stderr.startswith("error: --out"), proc.stderr
    assert proc.stdout.splitlines() == [
        "note: optimizer.name is openai (the file says canonical): dropped the file's optimizer.mu, which openai "
        "does not take"
    ]


@pytest.mark.unit
def test_a_tune_grid_over_the_strategy_builds_each_trials_config():
    """A trial's config comes from the base mapping with its grid values over it: a value that
    switches optimizer.name drops the base file's keys the strategy does not take (mu, csa, …)."""
    from es_ray.commands import tune

    base = tune.resolved_base(str(ROOT / "configs/cartpole.yaml"), ["stop.generations=3"])
    assert "mu" in base["optimizer"]
    with pytest.warns(
        UserWarning, match=r"optimizer.name is ga \(the file says canonical\): dropped the file's optimizer.mu"
    ):
        ga = tune.trial_config_of({"base": base, "overrides": {"optimizer.name": "ga", "optimizer.lam": 40}})
    assert ga.optimizer.name == "ga" and ga.optimizer.params.lam == 40 and ga.stop.generations == 3
    canonical = tune.trial_config_of({"base": base, "overrides": {"optimizer.mu": 3}})
    assert canonical.optimizer.name == "canonical" and canonical.optimizer.params.mu == 3
    old = tune.trial_config_of({"sets": ["stop.generations=2"], "overrides": {"seed": 4}})  # 0.2.0's sweeps
    assert old.seed == 4 and old.stop.generations == 2


def _declared_checks(cls=None, prefix=""):
    import dataclasses

    from es_ray.config import Config, OptimizerConfig

    for f in dataclasses.fields(cls or Config):
        default = f.default_factory() if f.default is dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default) and not isinstance(default, OptimizerConfig):
            yield from _declared_checks(type(default), f"{prefix}{f.name}.")
        elif f.metadata.get("check") is not None:
            yield f"{prefix}{f.name}", f.metadata["check"]


@pytest.mark.unit
def test_each_declared_constraint_is_checked_with_its_keys_error_line():
    """Constraints are declared with their keys (es_ray.config.key(..., check)) and checked for
    every key alike: a value just outside each one is an error on that key, naming its allowed values."""
    from es_ray.config import Each, OneOf

    checks = dict(_declared_checks())
    assert len(checks) >= 25 and {"env.reset", "policy.box_action", "workers.num", "stop.time_s"} <= set(checks)
    for key, check in checks.items():
        if isinstance(check, OneOf):
            bad = "not-one-of-them"
        elif isinstance(check, Each):
            bad = [check.range.low - 1]
        elif check.low is not None:
            bad = check.low if check.open_low else check.low - 1
        else:
            bad = check.high + 1
        with pytest.raises(ConfigError) as raised:
            load_config(None, [f"{key}={bad}"])
        assert raised.value.key == key and raised.value.allowed == check.allowed, (key, str(raised.value))
        if isinstance(check, OneOf):
            for choice in check.choices:  # and each allowed value passes its check
                assert check.holds(choice)


@pytest.mark.unit
def test_dispatchers_per_relay_is_refused_where_no_relays_deal():
    assert (
        load_config(None, ["workers.dispatch=relayed", "workers.dispatchers_per_relay=4"]).workers.dispatchers_per_relay
        == 4
    )
    load_config(None, ["workers.dispatch=auto", "workers.dispatchers_per_relay=4"])
    for dispatch in ("direct", "per_node"):
        with pytest.raises(ConfigError, match="workers.dispatchers_per_relay"):
            load_config(None, [f"workers.dispatch={dispatch}", "workers.dispatchers_per_relay=4"])
