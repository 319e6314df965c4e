"""Configs saved by older es_ray versions (tests/data/saved_configs: the config.yaml that es_ray
0.1, 0.2 and 0.3 wrote for configs/cartpole.yaml and configs/atari/pong.yaml) read through the
numbered upgrade steps of es_ray.config.upgrades, each step tested on a file of its version."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from es_ray.config import SCHEMA_VERSION, ConfigError, dump_yaml, load_config
from es_ray.config.upgrades import STEPS, upgrade_saved, version_of

pytestmark = pytest.mark.unit
SAVED = Path(__file__).resolve().parent / "data" / "saved_configs"


def _saved(version: int, name: str) -> dict:
    return yaml.safe_load((SAVED / f"v{version}_{name}.yaml").read_text())


def test_every_step_has_saved_configs_of_its_version_and_the_chain_reaches_today():
    assert sorted(STEPS) == list(range(1, SCHEMA_VERSION))
    for version in range(1, SCHEMA_VERSION + 1):
        for name in ("cartpole", "pong"):
            assert version_of(_saved(version, name)) == version, (version, name)


def test_step_1_drops_the_flat_optimizer_keys_and_atari_played_gymnasium():
    data = _saved(1, "pong")
    assert {"step", "momentum", "weight_decay", "batch_size"} <= set(data["optimizer"])  # 0.1's flat schema
    STEPS[1](data)
    assert set(data["optimizer"]) == {"name", "lam", "mu", "sigma", "lr", "csa"}
    assert data["env"]["preprocessing"] == "gymnasium"
    cartpole = _saved(1, "cartpole")
    STEPS[1](cartpole)
    assert "preprocessing" not in cartpole["env"]  # not an Atari run: its default stays


def test_step_2_reloads_the_rom_and_computes_the_mlp_with_torch():
    pong, cartpole = _saved(2, "pong"), _saved(2, "cartpole")
    STEPS[2](pong)
    STEPS[2](cartpole)
    assert pong["env"]["reset"] == "reload" and pong["env"]["preprocessing"] == "paper"  # 0.2's own value stays
    assert cartpole["policy"]["backend"] == "torch" and "reset" not in cartpole["env"]


@pytest.mark.parametrize("name", ["cartpole", "pong"])
def test_a_config_of_today_needs_no_step(name):
    data = _saved(SCHEMA_VERSION, name)
    assert upgrade_saved(copy.deepcopy(data)) == data


@pytest.mark.parametrize(
    ("version", "name", "expect"),
    [
        (1, "pong", {"preprocessing": "gymnasium", "reset": "reload", "backend": "torch"}),
        (1, "cartpole", {"preprocessing": "paper", "reset": "snapshot", "backend": "torch"}),
        (2, "pong", {"preprocessing": "paper", "reset": "reload", "backend": "torch"}),
        (2, "cartpole", {"preprocessing": "paper", "reset": "snapshot", "backend": "torch"}),
        (3, "pong", {"preprocessing": "paper", "reset": "snapshot", "backend": "numpy"}),
    ],
)
def test_each_saved_config_loads_as_it_ran(version, name, expect):
    config = load_config(SAVED / f"v{version}_{name}.yaml", saved=True)
    got = {"preprocessing": config.env.preprocessing, "reset": config.env.reset, "backend": config.policy.backend}
    assert got == expect


def test_a_config_saved_today_carries_its_version_and_reads_back_the_same(tmp_path):
    config = load_config(Path(__file__).resolve().parents[1] / "configs/atari/pong.yaml")
    text = dump_yaml(config)
    assert text.startswith(f"schema_version: {SCHEMA_VERSION}\n")
    (tmp_path / "config.yaml").write_text(text)
    assert load_config(tmp_path / "config.yaml", saved=True) == config
    assert load_config(tmp_path / "config.yaml") == config  # given as --config: read as saved, not refused


def test_a_version_newer_than_this_es_ray_is_one_error(tmp_path):
    (tmp_path / "config.yaml").write_text(f"schema_version: {SCHEMA_VERSION + 1}\nseed: 1\n")
    with pytest.raises(ConfigError, match=rf"schema_version: {SCHEMA_VERSION + 1}: this es_ray reads versions 1 to"):
        load_config(tmp_path / "config.yaml", saved=True)
