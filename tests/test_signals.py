"""Ctrl-C and SIGTERM: never swallowed, never acted on in the middle of Ray's start-up."""

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from es_ray.runtime.signals import Interrupted, catch_signals, deferred_signals


@pytest.fixture
def handlers():
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, h in before.items():
        signal.signal(s, h)


@pytest.mark.unit
def test_an_interrupt_is_not_an_exception_that_a_library_swallows(handlers):
    """Ray's start-up catches `Exception`, logs it and goes on: the run then ignored a Ctrl-C."""
    catch_signals()
    swallowed = False
    with pytest.raises(Interrupted) as caught:
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1)
        except Exception:  # what Ray's services.py does
            swallowed = True
    assert not swallowed and caught.value.exit_code == 130


@pytest.mark.parametrize("signum,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_inside_ray_get_comes_out_as_that_signal(handlers, ray_local, signum, code):
    """Ray's check for signals inside `ray.get` knows only KeyboardInterrupt: an exception of
    another kind came out as a SystemError (a traceback and exit status 1 for a Ctrl-C), and the
    KeyboardInterrupt it raises instead is not the handler's, so it must be made the signal again."""

    @ray_local.remote
    def slow():
        time.sleep(30)

    ref = slow.remote()
    catch = catch_signals()
    timer = threading.Timer(1.0, os.kill, (os.getpid(), signum))
    timer.start()
    t0 = time.time()
    with pytest.raises(KeyboardInterrupt) as caught:
        ray_local.get(ref, timeout=60)
    timer.join()
    ray_local.cancel(ref, force=True)
    stop = catch.interrupted(caught.value)
    assert time.time() - t0 < 20
    assert isinstance(stop, Interrupted) and stop.exit_code == code


@pytest.mark.unit
def test_a_plain_keyboard_interrupt_is_only_made_a_signal_that_came(handlers):
    catch = catch_signals()
    ctrl_c = KeyboardInterrupt()
    assert catch.interrupted(ctrl_c) is ctrl_c  # Python's own Ctrl-C: nothing seen here
    with pytest.raises(Interrupted):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(1)
    assert catch.interrupted(ctrl_c).exit_code == 143


@pytest.mark.unit
@pytest.mark.parametrize("signum,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_while_ray_starts_is_raised_once_it_has(handlers, signum, code):
    catch_signals()
    reached = []
    with pytest.raises(Interrupted) as caught:
        with deferred_signals():
            os.kill(os.getpid(), signum)
            time.sleep(0.2)
            reached.append("the rest of the block")  # not cut in the middle
    assert reached and caught.value.exit_code == code
    assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN  # handled: a second Ctrl-C waits for the checkpoint


@pytest.mark.unit
def test_with_python_s_own_handler_a_deferred_ctrl_c_is_a_keyboard_interrupt(handlers):
    signal.signal(signal.SIGINT, signal.default_int_handler)
    with pytest.raises(KeyboardInterrupt):
        with deferred_signals():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.2)
    with deferred_signals():  # nothing came: nothing raised
        pass


@pytest.mark.slow
def test_ctrl_c_at_any_moment_of_the_start_stops_with_one_line_and_leaves_no_ray(tmp_path):
    """SIGINT at moments across the command's start (imports, the config, Ray's start-up, the
    driver's): exit 130 and one `interrupted` line, never a traceback, never a run that goes on;
    no process of the run is left."""
    sets = ["workers.num=1", "stop.generations=3", "stop.time_s=null", "eval.episodes=0", "noise.size=1000000"]
    args = [a for s in sets for a in ("--set", s)]
    for k, at in enumerate([0.3, 1.0, 2.0, 3.0, 4.0, 5.0]):
        proc = subprocess.Popen(
            [sys.executable, "-m", "es_ray.run", "--out", str(tmp_path / f"run{k}"), *args],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        time.sleep(at)
        if proc.poll() is not None:
            continue
        proc.send_signal(signal.SIGINT)
        try:
            err = proc.communicate(timeout=120)[1]
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            raise AssertionError(f"SIGINT at {at} s: the run did not stop within 120 s") from None
        lines = err.strip().splitlines()
        assert proc.returncode == 130, f"SIGINT at {at} s: rc {proc.returncode}: {lines[-5:]}"
        assert "Traceback" not in err and lines and lines[-1].startswith("interrupted (SIGINT)"), lines[-5:]
        time.sleep(1)
        left = subprocess.run(["pgrep", "-s", str(proc.pid)], capture_output=True, text=True).stdout.split()
        assert not left, f"SIGINT at {at} s left processes of the run: {left}"


@pytest.mark.unit
def test_a_signal_outside_the_generations_says_what_the_directory_holds(tmp_path):
    """A Ctrl-C while Ray starts or shuts down has no checkpoint line of the driver's: the run
    directory says whether there is something to resume (a config alone: generation 0)."""
    from es_ray.runtime.launch import on_disk_line

    assert on_disk_line(tmp_path, "interrupted (SIGINT)").endswith("nothing to resume")
    (tmp_path / "config.yaml").write_text("seed: 0\n")
    line = on_disk_line(tmp_path, "interrupted (SIGINT)", shown="s3://bucket/run")
    assert "starts again at 0" in line and line.endswith("--resume s3://bucket/run")


@pytest.mark.unit
def test_ray_shuts_down_whole_when_a_signal_comes_meanwhile(handlers, monkeypatch):
    """Cut in the middle of ray.shutdown, Ray's core worker ended the process with status 1."""
    import ray

    from es_ray.runtime import resources

    done = []

    def shutdown():
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.2)
        done.append("all of it")

    monkeypatch.setattr(resources, "connect_ray", lambda *a: resources.Connection(connected=True, joined=False))
    monkeypatch.setattr(ray, "shutdown", shutdown)
    catch_signals()
    with pytest.raises(Interrupted):
        with resources.ray_session(None):
            pass
    assert done == ["all of it"]
