"""Where a machine's CPU time went over a stretch of a run, read from Linux's /proc: es_ray's
training workers, its evaluation worker, its driver, Ray's own processes (raylet, GCS, agents),
everything else, idle, and stolen by the hypervisor.

A speed ratio on a small machine hides this. On 2 cores, every CPU-second that the driver or
the raylet takes is one that the workers do not get, and a core left idle at a generation's end
is lost too. Each share is a fraction of the machine's whole CPU time (cores × wall) over the
stretch, so the shares add up to 1. Off Linux, `snapshot` returns None and callers leave the
split out.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

ROLES = ("training_workers", "evaluation_workers", "driver", "ray_processes")
MACHINE_FIELDS = ("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal")


def role(comm: str, cmdline: str, training: bool) -> str | None:
    """A process's role from its name (Ray names an actor's process ray::<class>), its command
    line and whether it is one of the training workers (evaluation workers are Workers too);
    None for a process that is not part of the run."""
    if comm.startswith("ray::Worker"):
        return "training_workers" if training else "evaluation_workers"
    if comm.startswith("ray::Driver"):
        return "driver"
    if comm.startswith("ray::") or comm in ("raylet", "gcs_server") or "/site-packages/ray/" in cmdline:
        return "ray_processes"
    return None


@dataclass(frozen=True)
class CpuSnapshot:
    machine: dict[str, int]  # /proc/stat's CPU totals, in clock ticks, read before the processes
    processes: dict[int, tuple[str, int]]  # pid -> (role, user + system ticks), run processes only
    machine_after: dict[str, int] | None = None  # the same totals read after the processes (None: `machine`)


def _process(pid: str, training: bool) -> tuple[str, int] | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            cmdline = f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:  # gone since the listing, or not ours to read
        return None
    comm = stat[stat.index("(") + 1 : stat.rindex(")")]  # a name may hold spaces and parentheses
    r = role(comm, cmdline, training)
    if r is None:
        return None
    fields = stat[stat.rindex(")") + 2 :].split()  # fields 3 … of proc(5): utime, stime are 14, 15
    return r, int(fields[11]) + int(fields[12])


def snapshot(training_pids: set[int] | None = None) -> CpuSnapshot | None:
    """The machine's and the run's processes' CPU times now; every Worker process counts as a
    training worker unless `training_pids` names the training workers."""
    # The machine's totals both before and after the walk over the processes (which takes a while
    # on a loaded machine): a window of `shares` then runs from one snapshot's first reading to
    # the next one's last, and holds every process tick counted in it (so the shares sum to 1).
    before = _machine()
    if before is None:
        return None
    processes = {}
    for pid in os.listdir("/proc"):
        training = training_pids is None or (pid.isdigit() and int(pid) in training_pids)
        if pid.isdigit() and (p := _process(pid, training)) is not None:
            processes[int(pid)] = p
    return CpuSnapshot(before, processes, _machine() or before)


def _machine() -> dict[str, int] | None:
    try:
        with open("/proc/stat") as f:
            totals = [int(x) for x in f.readline().split()[1:9]]
    except OSError:
        return None
    if len(totals) < len(MACHINE_FIELDS):  # a kernel before 2.6.11 has no steal column
        return None
    return dict(zip(MACHINE_FIELDS, totals, strict=True))


def shares(before: CpuSnapshot, after: CpuSnapshot) -> dict[str, float]:
    """Each role's share of the machine's CPU time between the two snapshots, and "other" (busy
    time of processes outside the run, the kernel's included), "idle" and "steal". A process
    started in between counts from its start; one that ended in between is left out of its
    role (its time falls to "other")."""
    end = after.machine_after or after.machine
    machine = {k: end[k] - before.machine[k] for k in MACHINE_FIELDS}
    total = max(sum(machine.values()), 1)
    used = dict.fromkeys(ROLES, 0)
    for pid, (r, ticks) in after.processes.items():
        was = before.processes.get(pid)
        used[r] += ticks - (was[1] if was is not None else 0)  # a renamed process (ray::IDLE → an actor): its new role
    busy = sum(machine[k] for k in ("user", "nice", "system", "irq", "softirq"))
    out = {r: used[r] / total for r in ROLES}
    out["other"] = max(busy - sum(used.values()), 0) / total
    out["idle"] = (machine["idle"] + machine["iowait"]) / total
    out["steal"] = machine["steal"] / total
    return {k: round(v, 4) for k, v in out.items()}
