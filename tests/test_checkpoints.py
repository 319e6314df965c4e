"""Checkpoints: atomic, checksummed, no pickle; damaged ones reported and skipped on resume."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from es_ray.runs import checkpoint as ckpt
from es_ray.runtime.launch import run_training as train
from tests.helpers import assert_same_theta, quiet, small_cartpole

ROOT = Path(__file__).resolve().parents[1]
QUIET = dict(echo=quiet)


def cartpole(*sets):
    """The shared small run on 2 workers, its strategy the sets' optimizer.name (canonical if none)."""
    names = [s.split("=", 1)[1] for s in sets if s.startswith("optimizer.name=")]
    return small_cartpole(names[0] if names else "canonical", 2, 100, *sets)


def make_checkpoint(run, generation, theta):
    config = cartpole()
    return ckpt.save(
        run,
        ckpt.Checkpoint(
            generation,
            10 * generation,
            12 * generation,
            1.5,
            theta,
            {"theta": theta, "sigma": 0.1, "path": np.zeros_like(theta)},
            {"state": {"state": 1, "inc": 3}},
            config,
        ),
    )


@pytest.mark.unit
def test_checkpoint_round_trip_and_no_pickle(tmp_path):
    theta = np.arange(5, dtype=np.float32)
    path = make_checkpoint(tmp_path, 3, theta)
    assert path.name == "gen_000003"
    assert {p.suffix for p in path.iterdir()} <= {".npy", ".npz", ".json", ".yaml"}
    c = ckpt.load(path)
    assert c.generation == 3 and c.frames == 30 and c.theta.tobytes() == theta.tobytes()
    assert c.optimizer["sigma"] == 0.1 and c.rng_state == {"state": {"state": 1, "inc": 3}}
    assert c.config == cartpole()
    with np.load(path / "optimizer.npz", allow_pickle=False) as z:
        assert set(z.files) == {"theta", "sigma", "path"}


@pytest.mark.unit
def test_crash_during_save_leaves_previous_checkpoint_newest(tmp_path, monkeypatch):
    make_checkpoint(tmp_path, 1, np.ones(4, np.float32))

    def crash(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", crash)
    with pytest.raises(OSError):
        make_checkpoint(tmp_path, 2, np.full(4, 2, np.float32))
    assert [p.name for p in ckpt.list_checkpoints(tmp_path)] == ["gen_000001"]  # the half-written one is hidden
    assert ckpt.latest_valid(tmp_path).generation == 1


@pytest.mark.unit
def test_corrupt_checkpoint_is_reported_and_skipped(tmp_path):
    make_checkpoint(tmp_path, 1, np.ones(4, np.float32))
    newest = make_checkpoint(tmp_path, 2, np.full(4, 2, np.float32))
    data = bytearray((newest / "theta.npy").read_bytes())
    data[-1] ^= 0xFF
    (newest / "theta.npy").write_bytes(bytes(data))
    with pytest.raises(ckpt.CheckpointError, match="checksum"):
        ckpt.load(newest)
    warnings = []
    c = ckpt.latest_valid(tmp_path, warn=warnings.append)
    assert c.generation == 1 and c.theta.tolist() == [1, 1, 1, 1]
    assert len(warnings) == 1 and "gen_000002" in warnings[0] and "checksum" in warnings[0]
    (tmp_path / "checkpoints" / "gen_000001" / "state.json").write_text("{not json")
    assert ckpt.latest_valid(tmp_path, warn=warnings.append) is None


@pytest.mark.unit
def test_prune_keeps_newest_and_marked(tmp_path):
    for g in range(1, 6):
        make_checkpoint(tmp_path, g, np.ones(3, np.float32))
    state = tmp_path / "checkpoints" / "gen_000002" / "state.json"
    s = json.loads(state.read_text())
    s["mark"] = "1h/1B frames"
    state.write_text(json.dumps(s))
    ckpt.prune(tmp_path, 2)
    assert [p.name for p in ckpt.list_checkpoints(tmp_path)] == ["gen_000002", "gen_000004", "gen_000005"]


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _flip_one_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))


DAMAGE = {  # what happens to a checkpoint on a real disk: a write cut short, a flipped bit, a lost file
    "truncated": lambda c: _truncate(c / "theta.npy"),
    "one byte flipped": lambda c: _flip_one_byte(c / "optimizer.npz"),
    "a file deleted": lambda c: (c / "theta.npy").unlink(),
}


def test_resume_falls_back_past_a_damaged_checkpoint(kept_actors, tmp_path):
    """Each damage to the newest checkpoint: --resume warns, names it, resumes from the older
    one and ends bit-identical to the uninterrupted run."""
    import shutil

    silent = {**QUIET, "actors": kept_actors}
    run = tmp_path / "run"
    train(cartpole("stop.generations=4"), run, **silent)
    straight = np.load(run / "theta.npy")  # the θ of the run as it first finished, uninterrupted
    for name, damage in DAMAGE.items():
        copy = tmp_path / name.replace(" ", "_")
        shutil.copytree(run, copy)
        newest = ckpt.list_checkpoints(copy)[-1]
        damage(newest)
        (copy / "theta.npy").unlink()  # written again by the resumed run
        lines = []
        train(cartpole("stop.generations=4"), copy, resume=True, echo=lines.append, actors=kept_actors)
        assert any("skipping corrupt checkpoint" in line and newest.name in line for line in lines), (name, lines)
        assert any("resumed from checkpoint gen_000003" in line for line in lines), name
        assert_same_theta(copy, straight)


def test_resume_with_every_checkpoint_damaged_is_one_error_before_ray(tmp_path):
    """No valid checkpoint left: `--resume` is one `error:` line naming each and why, exit 2,
    and no Ray started (decided before any actor)."""
    for g in (1, 2):
        make_checkpoint(tmp_path / "run", g, np.ones(4, np.float32))
    (tmp_path / "run" / "config.yaml").write_text((ROOT / "configs" / "cartpole.yaml").read_text())
    DAMAGE["truncated"](tmp_path / "run" / "checkpoints" / "gen_000002")
    DAMAGE["a file deleted"](tmp_path / "run" / "checkpoints" / "gen_000001")
    proc = subprocess.run(
        [sys.executable, "-m", "es_ray.run", "--resume", str(tmp_path / "run")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: --resume: ") and "has no valid checkpoint" in lines[0]
    assert "gen_000002" in lines[0] and "gen_000001" in lines[0] and "Traceback" not in proc.stderr
    assert "Ray" not in proc.stdout + proc.stderr.replace("error: --resume", "")
