"""Part d, memory: the noise table and N workers; resident memory per worker process and for the
node, the table counted once (PSS / USS from /proc)."""

from __future__ import annotations

import os


def _mem(pid: int) -> dict:
    import psutil

    info = psutil.Process(pid).memory_full_info()
    return {"rss": info.rss, "pss": info.pss, "uss": info.uss}


def memory(driver, noise_bytes: int) -> dict:
    """Resident memory of the workers and of every Ray process of this node."""
    import psutil
    import ray
    from ray._private.internal_api import memory_summary

    workers = [_mem(pid) for pid in ray.get(driver.worker_pids.remote())]
    session = []
    for proc in psutil.process_iter(["cmdline"]):
        cmd = " ".join(proc.info["cmdline"] or [])
        if "ray::" in cmd or "raylet" in cmd or "gcs_server" in cmd or proc.pid == os.getpid():
            try:
                session.append(_mem(proc.pid))
            except (psutil.Error, OSError):
                pass
    summary = memory_summary(address=ray.get_runtime_context().gcs_address, stats_only=True)
    line = next((line for line in summary.splitlines() if "Plasma memory usage" in line), "")
    mib = 2**20
    return {
        "noise_table_mib": noise_bytes / mib,
        "workers": len(workers),
        "object_store": line.strip(),
        "worker_rss_mib": [round(w["rss"] / mib) for w in workers],
        "worker_uss_mib": [round(w["uss"] / mib) for w in workers],
        "node_pss_mib": round(sum(p["pss"] for p in session) / mib),
        "node_pss_if_each_worker_copied_the_table_mib": round(
            (sum(p["pss"] for p in session) + (len(workers) - 1) * noise_bytes) / mib
        ),
    }
