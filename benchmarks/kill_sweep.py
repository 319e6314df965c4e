"""A kill-point sweep: runs killed at random moments and resumed end on the uninterrupted θ.

    python benchmarks/kill_sweep.py [--kills 50] [--signals INT KILL] [--where local s3]
                                    [--generations 12] [--load 1] [--seed 0] [--window start]
                                    [--out results.json]

One uninterrupted CartPole run (stop.generations only: a wall-clock budget would stop a loaded
machine sooner) gives the reference θ and its wall time T. Then, for each place (a local run
directory, or an S3 prefix on moto_server started here on 127.0.0.1) and signal (SIGINT, or
SIGKILL of the whole process group), `--kills` runs each get the signal at a moment drawn
uniformly from [0, T] — during start-up, generations, checkpoint writes and uploads alike —
(`--window directory`: from [0, T − T_dir] after the killed run's config.yaml appeared, T_dir
when the reference run's did, so that every kill leaves a directory to resume, however long
the loaded machine takes to start) while `--load` processes spin on the CPUs
(the reference run's too). Each killed run is then resumed with
`python -m es_ray.run --resume` from another working directory (the same staging root, as on
the same machine) until it finishes, and its θ compared with the reference, bit for bit. A run
killed before its directory exists has nothing to resume and is counted apart.

Bounded: every command has a time limit, the sweep stops at `--budget-s`. Prints one line per
kill and a summary; `--out` gets every outcome as JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUN_LIMIT_S = 300  # one command's limit
SETS = [
    "env.max_episode_steps=200",
    "optimizer.lam=12",
    "workers.num=1",
    "noise.size=1000000",
    "stop.eval_return=null",
    "stop.time_s=null",
    "checkpoint.every=1",
    "eval.episodes=0",
    "policy.hidden=[8]",
]


def theta_hash(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


@contextlib.contextmanager
def moto_server(env: dict):
    """moto's S3 server on a free port of 127.0.0.1, its environment in `env`, and a bucket."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = subprocess.Popen(
        [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    env.update(
        AWS_ACCESS_KEY_ID="testing",
        AWS_SECRET_ACCESS_KEY="testing",
        AWS_ENDPOINT_URL=f"http://127.0.0.1:{port}",
        AWS_REGION="us-east-1",
        AWS_EC2_METADATA_DISABLED="true",
    )
    os.environ.update({k: v for k, v in env.items() if k.startswith("AWS_")})  # this process reads the URIs too
    deadline = time.time() + 60
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            if server.poll() is not None or time.time() > deadline:
                raise RuntimeError("moto_server did not start") from None
            time.sleep(0.1)
    from pyarrow import fs as pafs

    pafs.S3FileSystem(
        endpoint_override=env["AWS_ENDPOINT_URL"], region="us-east-1", allow_bucket_creation=True
    ).create_dir("sweep")
    try:
        yield "s3://sweep"
    finally:
        server.terminate()
        server.wait(timeout=30)


def run(args: list[str], env: dict, cwd: Path, limit: float = RUN_LIMIT_S) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "es_ray.run", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=limit
    )


def final_theta(where: str, env: dict) -> str | None:
    if where.startswith("s3://"):
        from es_ray.runs.storage import open_remote

        try:
            return theta_hash(open_remote(where).read_bytes("theta.npy"))
        except OSError:
            return None
    path = Path(where) / "theta.npy"
    return theta_hash(path.read_bytes()) if path.is_file() else None


def has_config(where: str) -> bool:
    if where.startswith("s3://"):
        from es_ray.runs.storage import open_remote

        return "config.yaml" in open_remote(where).files()
    return (Path(where) / "config.yaml").exists()


def exists(where: str, env: dict) -> bool:
    if where.startswith("s3://"):
        from es_ray.runs.storage import open_remote

        return bool(open_remote(where).files())
    return Path(where).exists()


def timed_reference(out: Path, env: dict, sets: list[str]) -> tuple[subprocess.CompletedProcess, float]:
    """The uninterrupted run, and how many seconds after its start its config.yaml appeared
    (from then on a kill leaves a run directory to resume)."""
    t0 = time.time()
    proc = subprocess.Popen(
        [sys.executable, "-m", "es_ray.run", "--out", str(out), *sets],
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    dir_s = None
    while proc.poll() is None and time.time() - t0 < RUN_LIMIT_S:
        if dir_s is None and (out / "config.yaml").exists():
            dir_s = time.time() - t0
        time.sleep(0.05)
    _, err = proc.communicate(timeout=RUN_LIMIT_S)
    return subprocess.CompletedProcess(proc.args, proc.returncode, "", err), dir_s or 0.0


def killed_run(
    where: str, sig: int, at_s: float, env: dict, sets: list[str], cwd: Path, after_dir: bool = False
) -> str:
    """Start a run at `where`, send `sig` to its process group after `at_s` (`after_dir`: after
    its config.yaml appeared, however long the loaded machine took to get there); how it ended."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "es_ray.run", "--out", where, *sets],
        cwd=cwd,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    t0 = time.time()
    while after_dir and proc.poll() is None and not has_config(where) and time.time() - t0 < RUN_LIMIT_S:
        time.sleep(0.05)
    try:
        proc.wait(timeout=at_s)
        return f"finished before the signal (rc {proc.returncode})"
    except subprocess.TimeoutExpired:
        pass
    with contextlib.suppress(ProcessLookupError):
        if sig == signal.SIGKILL:
            os.killpg(proc.pid, signal.SIGKILL)
        else:
            os.kill(proc.pid, sig)
    try:
        proc.wait(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        return "did not stop within 120 s of SIGINT"
    if sig == signal.SIGKILL:  # what the group left behind (raylet, workers) goes with it
        time.sleep(1.0)
    elif proc.returncode != 128 + sig:  # a Ctrl-C ends in one line and 130: what else it said
        last = (proc.stderr.read() if proc.stderr else "").strip().splitlines()[-1:]
        return f"stopped (rc {proc.returncode}): {last[0] if last else ''}"
    return f"stopped (rc {proc.returncode})"


def sweep_one(
    where: str, sig: int, at_s: float, env: dict, sets: list[str], reference: str, work: Path, after_dir: bool = False
) -> dict:
    outcome = {"where": where, "signal": signal.Signals(sig).name, "at_s": round(at_s, 2)}
    if after_dir:
        outcome["after"] = "config.yaml"
    outcome["run"] = killed_run(where, sig, at_s, env, sets, ROOT, after_dir)
    if not exists(where, env):
        return {**outcome, "result": "no run directory yet"}
    elsewhere = Path(tempfile.mkdtemp(dir=work))
    for _ in range(3):  # a resume that is itself cut short (it never is here) would go on
        rc = run(["--resume", where], env, elsewhere)
        if rc.returncode == 0:
            break
        outcome.setdefault("resume_errors", []).append(rc.stderr.strip().splitlines()[-1:] or [f"rc {rc.returncode}"])
        if "error:" in rc.stderr:
            break
    theta = final_theta(where, env)
    outcome["theta"] = theta
    outcome["result"] = "equal" if theta == reference else ("not resumable" if theta is None else "another θ")
    return outcome


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--kills", type=int, default=50, help="kills for each place and signal")
    p.add_argument("--signals", nargs="+", default=["INT", "KILL"], choices=["INT", "KILL"])
    p.add_argument("--where", nargs="+", default=["local", "s3"], choices=["local", "s3"])
    p.add_argument("--generations", type=int, default=12)
    p.add_argument("--load", type=int, default=1, help="processes spinning on the CPUs meanwhile")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--budget-s", type=float, default=3 * 3600)
    p.add_argument(
        "--window",
        choices=["start", "directory"],
        default="start",
        help="kill moments from the command's start (default), or from when the reference run's directory appeared",
    )
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)
    rng = random.Random(args.seed)
    sets = [a for s in [*SETS, f"stop.generations={args.generations}"] for a in ("--set", s)]
    work = Path(tempfile.mkdtemp(prefix="kill_sweep-"))
    env = {**os.environ, "ES_RAY_STAGING": str(work / "staging"), "PYTHONPATH": str(ROOT)}
    load = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.load)]
    outcomes = []
    try:
        t0 = time.time()
        ref, dir_s = timed_reference(work / "reference", env, sets)
        wall = time.time() - t0
        if ref.returncode != 0:
            print(ref.stderr, file=sys.stderr)
            return 1
        reference = final_theta(str(work / "reference"), env)
        first = dir_s if args.window == "directory" else 0.0
        print(
            f"reference θ {reference} in {wall:.1f} s ({args.generations} generations, loaded), its directory "
            f"at {dir_s:.1f} s; kills drawn from "
            + (f"[0, {wall - first:.1f}] s after a run's config.yaml appears" if first else f"[0, {wall:.1f}] s"),
            flush=True,
        )
        with contextlib.ExitStack() as stack:
            bucket = stack.enter_context(moto_server(env)) if "s3" in args.where else None
            trials = [(w, s) for w in args.where for s in args.signals for _ in range(args.kills)]
            rng.shuffle(trials)
            for k, (place, name) in enumerate(trials):
                if time.time() - t0 > args.budget_s:
                    print(f"budget of {args.budget_s:.0f} s spent after {k} kills", flush=True)
                    break
                where = f"{bucket}/run{k}" if place == "s3" else str(work / f"run{k}")
                sig = signal.SIGINT if name == "INT" else signal.SIGKILL
                at = rng.uniform(0, wall - first) if args.window == "directory" else rng.uniform(0, wall)
                o = sweep_one(where, sig, at, env, sets, reference, work, after_dir=args.window == "directory")
                outcomes.append(o)
                print(json.dumps(o), flush=True)
    finally:
        for proc in load:
            proc.kill()
    summary: dict = {}
    for o in outcomes:
        key = f"{'s3' if o['where'].startswith('s3://') else 'local'} SIG{o['signal'][3:]}"
        summary.setdefault(key, {}).setdefault(o["result"], 0)
        summary[key][o["result"]] += 1
    head = {"reference": reference, "wall_s": round(wall, 1), "directory_s": round(dir_s, 1), "window": args.window}
    print(json.dumps({**head, "summary": summary}, indent=1))
    if args.out:
        args.out.write_text(json.dumps({**head, "outcomes": outcomes, "summary": summary}, indent=1))
    return 0 if all(o["result"] in ("equal", "no run directory yet") for o in outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
