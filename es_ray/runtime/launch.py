"""One training run on Ray, start to stop: connect (or start Ray), check the CPUs, start the
`Driver` actor beside this process, hand each committed generation's metrics row to the
caller, and stop the run cleanly whichever way it ends: its budget, the caller's callback
asking for it, a callback that raised, SIGINT/SIGTERM or Ctrl-C (a checkpoint of the last
finished generation each time), or an error.

`python -m es_ray.run`, `es_ray.train` and the tests all come through `run_training`.
"""

from __future__ import annotations

import time
from pathlib import Path

import ray

from es_ray.config import Config
from es_ray.errors import RunError
from es_ray.runs.metrics import format_row
from es_ray.runs.rundir import RunDir
from es_ray.runtime import node_budget, resources
from es_ray.runtime.signals import Interrupted, catch_signals


class DriverLost(RunError):
    """The Driver actor's process died (SIGKILL, the OOM killer, its node lost) more often than
    run.max_restarts allows; the message says so and how to resume."""


class CallbackError(RuntimeError):
    """A callback raised: the run stopped with a checkpoint of the last finished generation.
    The message is the one line that names the callback, its error and how to resume."""


def callback_name(callback) -> str:
    return getattr(callback, "__qualname__", None) or type(callback).__qualname__


def run_training(
    config: Config,
    out: Path,
    address: str | None = None,
    echo=print,
    resume: bool = False,
    handle_signals: bool = False,
    callbacks=(),
    actors=None,
    on_row=None,
    in_trial: bool = False,
    storage=None,
    pulled=None,
) -> dict:
    """Run the driver until a stop condition and return the last metrics row (its `stop` says
    why: a budget's name, or `callback` when one asked for it). Each callback is called here,
    in this process, with each committed generation's row before the next generation starts;
    one that returns True (or a non-empty string, its reason) stops the run after that
    generation, with its checkpoint and theta.npy written. One that raises stops it as Ctrl-C
    does and raises `CallbackError`. With `handle_signals`, SIGINT or SIGTERM checkpoints the
    last finished generation and raises `Interrupted` carrying the line that says how to
    resume; without, Ctrl-C (KeyboardInterrupt) does the same and re-raises. `actors`: an
    es_ray.runtime.kept.KeptActors to start on, and to keep this run's actors in when it ends
    as planned (its stop condition, or a callback's), on a Ray that the caller started.
    `on_row(row)` sees every row, the last one too, and cannot stop the run (Tune's reports).
    `in_trial`: the run is a Ray Tune trial, whose placement group already holds its CPUs: the
    driver starts inside it (not pinned beside this process) and makes the noise table itself.
    A driver actor that dies is restarted from the newest checkpoint, up to run.max_restarts
    times, in every mode. `storage`: the run directory's URI (es_ray.runs.storage.RemoteDir),
    `out` being its local copy: what the run writes is uploaded there as it goes and at the
    end, `pulled` the checkpoints already there; the lines that say how to continue name it."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    from es_ray.runtime.driver import Driver
    from es_ray.runtime.noise_table import NoiseTableMaker
    from es_ray.runtime.pool import Members

    launched = {"launched": time.time()}
    shown = storage.uri if storage is not None else out  # what the lines that say how to continue name
    if resources.starts_ray_here(address):  # refused before Ray (and the noise table) start
        cpus = resources.local_cpus()
        members = Members.training(config, resources.num_workers(config, cpus))
        members.check(False, fixes=resources.run_fixes(config, cpus), echo=echo, have=cpus)
        node_budget.check(config, resources.num_workers(config, cpus))  # a θ this machine cannot hold
    # made while Ray starts (es_ray.runtime.noise_table); counter noise has none
    noise_table = None if in_trial or config.noise.source == "counter" else NoiseTableMaker(config)
    # a trial runs in Tune's Ray, which has the sweep's runtime_env already
    with resources.ray_session(address, None if in_trial else config.ray.runtime_env) as ray_connection:
        launched["ray"] = time.time()
        if not resume:  # resumable from now on, before any actor starts: its config first, whole or not at all
            RunDir(out).write_config(config)
            if storage is not None:
                storage.upload(Path(out) / "config.yaml", "config.yaml")
        catch = catch_signals() if handle_signals else None
        actors = actors if actors is not None and not ray_connection.connected else None  # a Ray of the caller's
        driver, finished = None, False
        mirror = tracking = None
        try:
            if storage is not None:
                from es_ray.runs.storage import Mirror

                mirror = Mirror(storage, out, pulled, warn=echo).start()
            if config.tracking.mlflow.uri is not None or config.tracking.wandb.project is not None:
                from es_ray.runs.tracking import Tracking

                trial = {"tune_trial": out.name} if in_trial else {}
                tracking = Tracking(config, out, str(shown), warn=echo, tags=trial)
            if mirror is not None or tracking is not None:
                on_row = _also(on_row, mirror, tracking)

            members = Members.training(config, resources.num_workers(config))  # what the driver's pool will hold
            if not in_trial:  # a trial's CPUs are its placement group's
                kept_cpus = actors.cpus() if actors is not None else 0.0
                members.check(ray_connection.joined, fixes=resources.run_fixes(config), echo=echo, kept_cpus=kept_cpus)
            # The driver runs beside this process, so the run directory is written on this machine.
            here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
            restarts, noise, run_dir = 0, None, str(out.resolve())
            while True:
                # The driver starts (and starts its workers) while the table is still being made.
                driver = actors.take() if actors is not None and not restarts else None
                if driver is not None:  # kept from the last run: a new Training on it and its workers
                    driver = begin_on(driver, config, run_dir, resume, launched)
                if driver is None:
                    keep = actors is not None
                    if in_trial:  # inside the trial's placement group, as its workers will be
                        driver = Driver.remote(config, run_dir, resume, False, launched, keep)
                    else:
                        driver = Driver.options(scheduling_strategy=here).remote(
                            config, run_dir, resume, True, launched, keep
                        )
                if noise_table is not None:
                    noise = noise or [noise_table.put()]  # once: a restarted driver maps the same table
                try:
                    last = drive(driver, members, out, echo, callbacks, noise, on_row, shown)
                    finished = True
                    return last
                except ray.exceptions.RaySystemError as exc:
                    # SIGINT or SIGTERM arrived while Ray deserialised a reply in this thread: Ray
                    # wraps what the handler raised, and the stop is still the signal's
                    if isinstance(exc.client_exc, (Interrupted, KeyboardInterrupt)):
                        raise exc.client_exc from None
                    raise
                except ray.exceptions.RayActorError as exc:
                    if exc.actor_init_failed:  # its constructor raised: a restart would raise again
                        raise
                    reason = actor_error_reason(exc)
                    if restarts >= config.run.max_restarts:
                        raise DriverLost(lost_line(out, reason, restarts, shown)) from None
                    restarts += 1
                    point = newest_checkpoint(out)
                    if point is None:  # the restart starts afresh: the lost attempt's rows go
                        RunDir(out).truncate_metrics(0)
                    start = f"checkpoint {point}" if point else "the start (no checkpoint yet)"
                    limit = config.run.max_restarts
                    echo(f"note: the driver actor died ({reason}); restart {restarts} of {limit}, from {start}")
                    resume = point is not None
        except ray.exceptions.RayTaskError as exc:  # the driver raised: its own kind of stop comes out as itself
            if isinstance(exc.cause, RunError):
                raise exc.cause from None
            raise
        except KeyboardInterrupt as caught:  # Interrupted too
            stop = catch.interrupted(caught) if catch is not None else caught
            line = checkpoint_line(driver, out, f"interrupted ({stop or 'KeyboardInterrupt'})", shown=shown)
            if isinstance(stop, Interrupted):
                stop.resume_line = line
            else:
                echo(line)
            if stop is caught:
                raise
            raise stop from None
        finally:
            kept = driver is not None and finished and actors is not None and keep_actors(actors, driver)
            if driver is not None and not kept:
                ray.kill(driver)  # its workers go with it (it owns them)
            if tracking is not None:  # the last rows, θ and the config as artifacts
                tracking.close("finished" if finished else "killed")
            if mirror is not None:  # what is left, the interrupted run's checkpoint too
                echo(f"note: uploading the run directory to {storage.uri}")
                mirror.close()


def _also(on_row, mirror, tracking):
    """`on_row`, then the row to the trackers (queued) and the mirror asked to upload (both
    work in threads of their own: neither holds up the next generation)."""

    def each(row: dict) -> None:
        if tracking is not None:
            tracking.row(row)
        if mirror is not None:
            mirror.request()
        if on_row is not None:
            on_row(row)

    return each


def keep_actors(actors, driver) -> bool:
    """Keep the driver of a run that ended as planned, its workers idle in it (a run that
    ended at its stop condition has released them already); False if it has died."""
    try:
        ray.get(driver.shutdown.remote())
    except ray.exceptions.RayActorError:
        return False
    actors.keep(driver)
    return True


def begin_on(driver, config: Config, run_dir: str, resume: bool, launched: dict):
    """Start the run on a driver kept from the last one (es_ray.runtime.kept); None if it has
    died since. Its Training raises here as a new driver's would on its first call."""
    try:
        ray.get(driver.begin.remote(config, run_dir, resume, True, launched))
    except ray.exceptions.RayActorError:
        return None
    return driver


def drive(driver, members, out: Path, echo, callbacks, noise: list | None, on_row=None, shown=None) -> dict:
    """One driver actor's life: its generations, each echoed, shown to `on_row` and (all but
    the last) to the callbacks, to the stop; the last row. Raises RayActorError if the actor
    dies on the way."""
    from es_ray.runtime.driver import generations

    for m in generations(driver, lambda pending: echo(members.pending_line(pending)), noise):
        if m.get("nothing_to_do"):  # a finished run resumed without a larger budget: one more would change θ
            stop = m["stop"]
            echo(f"nothing to do: the checkpoint already meets stop.{stop}; raise it with --set stop.{stop}=…")
            return {"stop": m["stop"]}
        for event in m["events"]:
            echo(f"note: {event}")
        echo(format_row(m))
        if on_row is not None:
            on_row(m)
        if not m["stop"]:
            reason = ask_callbacks(callbacks, m, driver, out, shown)
            if reason:
                ray.get(driver.finish.remote())
                m = {**m, "stop": "callback"}
                echo(f"note: {reason}")
        if m["stop"]:
            echo(f"stopped: {m['stop']} after {m['generation'] + 1} generations; run directory {shown or out}")
            return m
    raise RuntimeError("the driver stopped without a stop condition")  # generations() always ends on one


def newest_checkpoint(out: Path) -> str | None:
    """The name of the run's newest valid checkpoint (what a restart or a --resume starts
    from), or None when none was written yet."""
    from es_ray.runs import checkpoint as ckpt

    newest = ckpt.latest_valid(out, warn=lambda line: None)
    return None if newest is None else f"gen_{newest.generation:06d}"


def on_disk_line(out: Path, what: str, shown=None) -> str:
    """How to continue a run stopped by `what`, from what its directory holds: its newest
    checkpoint, or (a config and no checkpoint yet) generation 0."""
    if not (Path(out) / "config.yaml").exists():
        return f"{what} before the run started: nothing to resume"
    point = newest_checkpoint(out)
    where = f"checkpoint {point} is the newest" if point else "no generation had finished: it starts again at 0"
    return f"{what}: {where}; continue with: python -m es_ray.run --resume {shown or out}"


def lost_line(out: Path, reason: str, restarts: int, shown=None) -> str:
    times = f" after {restarts} restart{'s' if restarts != 1 else ''} (run.max_restarts)" if restarts else ""
    point = newest_checkpoint(out)
    where = f"checkpoint {point} is the newest" if point else "no checkpoint was written"
    return (
        f"the driver actor died ({reason}){times}; {where}; continue with: python -m es_ray.run --resume {shown or out}"
    )


def ask_callbacks(callbacks, row: dict, driver, out: Path, shown=None) -> str | None:
    """Each callback on the row, in order; the first that asks to stop gives the reason line. A
    callback that raises: checkpoint, then `CallbackError` naming it and its error."""
    for callback in callbacks:
        try:
            answer = callback(dict(row))
        except Exception as exc:
            what = f"callback {callback_name(callback)} raised {type(exc).__name__}: {exc}"
            raise CallbackError(checkpoint_line(driver, out, what, in_flight=False, shown=shown)) from exc
        if answer:
            why = f": {answer}" if isinstance(answer, str) else ""
            return f"callback {callback_name(callback)} stopped the run after generation {row['generation']}{why}"
    return None


def checkpoint_line(driver, out: Path, what: str, in_flight: bool = True, shown=None) -> str:
    """Checkpoint the last finished generation; the line that says so and how to continue
    (`in_flight`: a generation was being played, and is dropped)."""
    try:
        saved = ray.get(driver.save_interrupted.remote()) if driver is not None else None
    except ray.exceptions.RayActorError:  # the driver is gone: what is on disk is what there is
        return on_disk_line(out, what, shown)
    if saved is None:
        return f"{what} before the first generation: nothing to resume"
    generation, path = saved
    when = f"in generation {generation}" if in_flight else f"after generation {generation - 1}"
    return (
        f"{what} {when}: checkpoint {Path(path).name} holds the {generation} "
        f"finished ones; continue with: python -m es_ray.run --resume {shown or out}"
    )


def actor_error_reason(exc: Exception) -> str:
    """Why the driver actor died, in one line: Ray's message without its header and the actor's
    id fields (class_name, actor_id, pid, …, one per tab-indented line); the constructor's own
    exception, when it raised, is the last line."""
    lines = [line for line in str(exc).splitlines() if line.strip()]
    if "creation task" in str(exc):  # the constructor raised: its exception is the last line
        return lines[-1].strip()
    reasons = [line.strip() for line in lines if not line.startswith((" ", "\t"))]
    reasons = [line for line in reasons if not line.startswith("The actor died unexpectedly before finishing")]
    return " ".join(reasons) if reasons else str(exc)
