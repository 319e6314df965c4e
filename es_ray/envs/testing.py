"""Small diagnostic environments, registered as `es_ray/<Name>-v0`.

They let tests and benchmarks exercise the runtime without an emulator: a null
environment (dispatch cost), NaN rewards, environments that raise or hang.
"""

from __future__ import annotations

import os
import tempfile
import time

import gymnasium as gym
import numpy as np


class NullEnv(gym.Env):
    """One step, zero reward: the cost of an episode is the runtime's alone."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, render_mode=None):
        self.render_mode = render_mode

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(4, np.float32), {}

    def step(self, action):
        return np.zeros(4, np.float32), 0.0, True, False, {}


class NanRewardEnv(NullEnv):
    """Ten steps; the return is NaN when the first action is 1, else the number of 0 actions."""

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.nan = 0, False
        return self.np_random.uniform(-1, 1, 4).astype(np.float32), {}

    def step(self, action):
        if self.t == 0 and action == 1:
            self.nan = True
        self.t += 1
        reward = float("nan") if self.nan else float(action == 0)
        return self.np_random.uniform(-1, 1, 4).astype(np.float32), reward, self.t >= 10, False, {}


class CrashingEnv(NullEnv):
    """Raises on every step: an episode can never be played."""

    def step(self, action):
        raise RuntimeError("emulator exploded")


class SlowEnv(NullEnv):
    """Twenty steps of 5 ms each: a 0.1 s episode whose length does not depend on the policy.
    Each reset touches `<STARTED>/<pid>`, so that a test can wait until a given worker process
    is playing (an event, not a sleep)."""

    STARTED = os.path.join(tempfile.gettempdir(), "es_ray_slow_started")

    def reset(self, *, seed=None, options=None):
        self.t = 0
        os.makedirs(self.STARTED, exist_ok=True)
        with open(os.path.join(self.STARTED, str(os.getpid())), "a"):
            pass
        return super().reset(seed=seed, options=options)

    def step(self, action):
        time.sleep(0.005)
        self.t += 1
        return np.zeros(4, np.float32), float(action), self.t >= 20, False, {}


class HangOnceEnv(NullEnv):
    """The first episode played on this machine (per marker file) hangs until `RELEASE` exists,
    for at most `LIMIT_S`, and then creates `EXPIRED`; the rest are instant. The marker
    `<tmp>/es_ray_hang_once` is created on hanging; delete it (and the other two) to re-arm."""

    MARKER = os.path.join(tempfile.gettempdir(), "es_ray_hang_once")
    RELEASE, EXPIRED = MARKER + ".release", MARKER + ".expired"
    LIMIT_S = 120.0

    def step(self, action):
        try:
            fd = os.open(self.MARKER, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return super().step(action)
        os.close(fd)
        deadline = time.monotonic() + self.LIMIT_S
        while not os.path.exists(self.RELEASE):
            if time.monotonic() > deadline:
                open(self.EXPIRED, "w").close()  # nobody ended this hang: the runtime waited it out
                break
            time.sleep(0.05)
        return super().step(action)


def register() -> None:
    for name, cls in (
        ("Null", NullEnv),
        ("NanReward", NanRewardEnv),
        ("Crashing", CrashingEnv),
        ("Slow", SlowEnv),
        ("HangOnce", HangOnceEnv),
    ):
        env_id = f"es_ray/{name}-v0"
        if env_id not in gym.envs.registry:
            gym.register(env_id, entry_point=f"es_ray.envs.testing:{cls.__name__}")
