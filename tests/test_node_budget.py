"""A model too large for the node is refused before Ray starts, in one line."""

import json
import struct
import subprocess
import sys

import pytest

from es_ray.config import ConfigError, load_config
from es_ray.runtime import node_budget

GIB = 2**30


def fake_weights(path, entries: int) -> None:
    """A .safetensors file whose header declares one float32 tensor of `entries` (no data: only the header is read)."""
    header = json.dumps({"w": {"dtype": "F32", "shape": [entries], "data_offsets": [0, 4 * entries]}}).encode()
    path.write_bytes(struct.pack("<Q", len(header)) + header)


@pytest.mark.unit
def test_the_estimate_counts_theta_as_the_run_holds_it(tmp_path):
    fake_weights(tmp_path / "model.safetensors", 250 * 2**20)  # θ of 1,000 MiB
    assert node_budget.model_parameters(str(tmp_path)) == 250 * 2**20
    model = [f"llm.model={tmp_path}", "workers.num=2"]
    full = load_config("configs/llm/countdown_qwen.yaml", model)  # θ on the node, plain SGD
    total, thetas, parts = node_budget.needed(full, 2)
    assert thetas == 5 and "a node dispatcher's θ" in parts  # driver, store, 2 candidates, dispatcher
    assert total == 5 * 2**30 * 1000 / 1024 + node_budget.RAY_BYTES + 2 * node_budget.PROCESS_BYTES
    lockstep = load_config(
        "configs/llm/countdown_qwen.yaml",
        [*model, "workers.theta=driver", "optimizer.noise=lowrank", "optimizer.rank=1", "workers.lockstep=2"],
    )
    assert node_budget.needed(lockstep, 2)[1] == 2  # no candidate copies, no dispatcher
    adam = load_config(None, ["objective.function=sphere", "objective.dim=1000", "optimizer.name=openai"])
    assert node_budget.needed(adam, 3)[1] == 2 + 2 + 3
    assert node_budget.needed(load_config(None, []), 2) is None  # a policy network: not known before it is built


@pytest.mark.unit
def test_a_run_that_does_not_fit_is_one_error_naming_the_estimate_and_what_is_available(tmp_path):
    fake_weights(tmp_path / "model.safetensors", 2**30)  # 4 GiB θ
    config = load_config("configs/llm/countdown_qwen.yaml", [f"llm.model={tmp_path}", "workers.num=2"])
    node_budget.check(config, 2, available=64 * GIB)  # fits: nothing said
    with pytest.raises(ConfigError) as refused:
        node_budget.check(config, 2, available=16 * GIB)
    line = str(refused.value)
    assert line.startswith("llm.model: the run needs about 22.2 GiB") and "16.0 GiB is available" in line
    assert "lockstep" in line and "\n" not in line


@pytest.mark.slow
def test_the_command_refuses_a_model_too_large_before_ray_starts(tmp_path):
    from es_ray.policies.causal_lm import make_random_model

    model = make_random_model(tmp_path / "model")
    fake_weights(model / "more.safetensors", 64 * 2**30)  # 256 GiB more θ than any machine here has
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "es_ray.run", "--config", "configs/llm/countdown_qwen.yaml"]
    cmd += ["--set", f"llm.model={model}", "--set", "workers.num=1", "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr[-2000:]
    assert lines[0].startswith("error: llm.model: the run needs about") and "is available" in lines[0]
    assert not out.exists()  # refused before the run directory (and Ray) existed
