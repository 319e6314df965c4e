"""The evaluation protocol (30 episodes on Ray workers) and its video."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from es_ray.config import load_config
from es_ray.runs import checkpoint as ckpt
from es_ray.runtime.launch import run_training as train
from tests.helpers import quiet, small_cartpole

ROOT = Path(__file__).resolve().parents[1]
QUIET = dict(echo=quiet)


def cartpole(*sets):
    """The shared small run on 2 workers, its strategy the sets' optimizer.name (canonical if none)."""
    names = [s.split("=", 1)[1] for s in sets if s.startswith("optimizer.name=")]
    return small_cartpole(names[0] if names else "canonical", 2, 100, *sets)


@pytest.mark.slow
def test_evaluate_30_episodes(kept_actors, tmp_path, ray_tmpdir):
    from es_ray.commands import evaluate

    a, b = tmp_path / "a", tmp_path / "b"
    train(cartpole("stop.generations=2"), a, **QUIET, actors=kept_actors)
    train(cartpole("stop.generations=2", "seed=5"), b, **QUIET, actors=kept_actors)
    kept_actors.end()  # the evaluations below start workers of their own: all the CPUs free
    assert evaluate.main([str(a), "--out", str(tmp_path / "a.json")]) == 0
    result = json.loads((tmp_path / "a.json").read_text())
    assert len(result["returns"]) == 30 and len(result["lengths"]) == 30
    assert result["mean"] == pytest.approx(np.mean(result["returns"]))
    assert result["source"].endswith("theta.npy")
    assert result["max_episode_steps"] == load_config(a / "config.yaml").env.max_episode_steps  # the run's cap
    assert len(set(result["returns"])) > 1  # different no-op / start states per episode
    newest = ckpt.list_checkpoints(b)[-1]
    assert evaluate.main([str(newest), "--episodes", "30"]) == 0
    # the default output goes beside the run's files; the checkpoint stays as written
    assert json.loads((b / "evaluation_gen_000002_seed0.json").read_text())["source"].endswith("gen_000002")
    assert not list(newest.glob("*evaluation*")) and ckpt.load(newest).generation == 2
    # More --workers than the CPUs of the Ray it would start: one error line, exit 2, nothing
    # written, and no Ray started (it would have made its folder in RAY_TMPDIR)
    cpus, ray_tmp = len(os.sched_getaffinity(0)), ray_tmpdir
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "es_ray.evaluate",
            str(a),
            "--workers",
            str(cpus + 1),
            "--episodes",
            str(cpus + 1),
            "--out",
            str(tmp_path / "none.json"),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
        env={**os.environ, "RAY_TMPDIR": str(ray_tmp)},
    )
    err = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(err) == 1, proc.stderr
    assert err[0].startswith(f"error: --workers: the job needs {cpus + 1} CPUs") and "--workers <=" in err[0]
    assert not (tmp_path / "none.json").exists() and not ray_tmp.exists()


@pytest.mark.slow
def test_video_is_a_playable_colour_mp4(kept_actors, tmp_path):
    import cv2

    from es_ray.commands import evaluate

    run = tmp_path / "pong"
    train(
        load_config(
            ROOT / "configs/atari/pong.yaml",
            [
                "env.max_episode_steps=50",
                "optimizer.lam=2",
                "optimizer.mu=1",
                "stop.generations=1",
                "stop.time_s=null",
                "noise.size=3000000",
                "eval.episodes=1",
                "policy.reference_prob=0.3",
                "policy.reference_size=16",
            ],
        ),
        run,
        **QUIET,
        actors=kept_actors,  # workers that may have loaded torch for an earlier test's network
    )
    kept_actors.end()  # the evaluation below starts workers of its own: all the CPUs free
    assert (
        evaluate.main(
            [
                str(run),
                "--episodes",
                "2",
                "--max-steps",
                "60",
                "--video",
                str(tmp_path / "video"),
                "--out",
                str(tmp_path / "e.json"),
            ]
        )
        == 0
    )
    result = json.loads((tmp_path / "e.json").read_text())
    video = result["videos"][0]
    assert video["return"] == result["returns"][0] and video["steps"] == result["lengths"][0] == 60
    cap = cv2.VideoCapture(video["path"])
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    assert len(frames) == 61  # the reset frame and one per agent step
    assert frames[0].shape == (210, 160, 3)
    colour = frames[30].astype(int)
    assert np.abs(colour[..., 0] - colour[..., 2]).max() > 30  # a colour image, not grayscale
