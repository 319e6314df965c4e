"""Every random stream of a run derives from the run seed, so results never depend on
which worker played which episode or in what order replies arrived."""

from __future__ import annotations

import numpy as np

NOISE_INDICES, INIT, TRAIN_EPISODE, EVAL_EPISODE, REFERENCE, EVALUATE = 0, 1, 2, 3, 4, 5
VALIDATION_EPISODE, BEHAVIOUR_EPISODE, POWER_ON = 6, 7, 8  # POWER_ON: env.power_on_seed's default


def stream(seed: int, *key: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=key)))


def episode_seed(seed: int, kind: int, generation: int, index: int) -> int:
    """Environment seed of episode `index` of `generation`, for TRAIN_EPISODE, EVAL_EPISODE
    (θ_t during training), VALIDATION_EPISODE (a strategy's extra episodes of its best, the
    Deep GA's elite candidates), BEHAVIOUR_EPISODE (novelty search's parents) or EVALUATE
    (`es_ray.evaluate`, generation = its --seed)."""
    ss = np.random.SeedSequence(seed, spawn_key=(kind, generation, index))
    return int(ss.generate_state(1, dtype=np.uint32)[0])


# SeedSequence's constants (numpy/random/bit_generator.pyx: O'Neill's seed_seq hashing)
_INIT_A, _MULT_A, _INIT_B, _MULT_B = 0x43B0D7E5, 0x931E8875, 0x8B51F9DD, 0x58F38DED
_MIX_MULT_L, _MIX_MULT_R, _XSHIFT, _POOL = 0xCA01F9DD, 0x4973F715, 16, 4
_WORD = 0xFFFFFFFF


def _words(n: int) -> list[int]:
    """An integer's 32-bit words, least significant first, as SeedSequence reads it."""
    out = [n & _WORD]
    while n > _WORD:
        n >>= 32
        out.append(n & _WORD)
    return out


def episode_seeds(seed: int, kind: int, generation: int, indices) -> list[int]:
    """[episode_seed(seed, kind, generation, k) for k in indices], the same numbers, computed
    for all at once: SeedSequence's hashing in uint32 arrays (a generation's λ seeds cost the
    driver 13 µs each one by one, tests/test_engine.py checks the two agree). Falls back to
    `episode_seed` where an argument is outside what the array path covers (negative numbers,
    an index of 2³² or more)."""
    idx = np.asarray(indices, dtype=np.int64)
    if min(seed, kind, generation) < 0 or (idx.size and (idx.min() < 0 or idx.max() > _WORD)):
        return [episode_seed(seed, kind, generation, int(k)) for k in idx]
    run = _words(seed)
    run += [0] * (_POOL - len(run))  # SeedSequence pads a short run entropy when there is a spawn key
    entropy = [np.full(idx.shape, w, np.uint32) for w in run + _words(kind) + _words(generation)]
    entropy.append(idx.astype(np.uint32))
    u32, hash_const = np.uint32, [_INIT_A]

    def hashmix(value):
        value = value ^ u32(hash_const[0])
        hash_const[0] = (hash_const[0] * _MULT_A) & _WORD
        value = value * u32(hash_const[0])
        return value ^ (value >> u32(_XSHIFT))

    def mix(x, y):
        result = u32(_MIX_MULT_L) * x - u32(_MIX_MULT_R) * y
        return result ^ (result >> u32(_XSHIFT))

    with np.errstate(over="ignore"):  # uint32 arithmetic wraps, as the C code's does
        pool = [hashmix(entropy[i]) for i in range(_POOL)]
        for src in range(_POOL):
            for dst in range(_POOL):
                if src != dst:
                    pool[dst] = mix(pool[dst], hashmix(pool[src]))
        for src in range(_POOL, len(entropy)):
            for dst in range(_POOL):
                pool[dst] = mix(pool[dst], hashmix(entropy[src]))
        # generate_state(1, uint32): the first word of the pool, hashed once more
        state = (pool[0] ^ u32(_INIT_B)) * u32((_INIT_B * _MULT_B) & _WORD)
        state ^= state >> u32(_XSHIFT)
    return state.tolist()
