"""Per-scene randomness derived from one master seed.

Scene i's random numbers come only from ``SeedSequence([master_seed, i, stream])``,
never from global state, so any scene can be rebuilt alone and scene i does
not depend on how many scenes are built or in which order. ``stream`` names
an independent purpose (sampling the scene, choosing variants, corrupting
disparity, ...) so that adding draws to one stage never shifts another.
"""
import zlib

import numpy as np


def stream_id(stream: str) -> int:
    """Stable 32-bit id of a stream name (CRC-32, identical on every platform)."""
    return zlib.crc32(stream.encode("utf-8"))


def scene_seed_sequence(master_seed: int, index: int, stream: str) -> np.random.SeedSequence:
    if master_seed < 0 or index < 0:
        raise ValueError("seeds and scene indices are non-negative integers")
    return np.random.SeedSequence([int(master_seed), int(index), stream_id(stream)])


def scene_rng(master_seed: int, index: int, stream: str) -> np.random.Generator:
    """The generator for one (master seed, scene index, purpose)."""
    return np.random.Generator(np.random.PCG64(scene_seed_sequence(master_seed, index, stream)))


def scene_int_seed(master_seed: int, index: int, stream: str) -> int:
    """A 32-bit integer seed for code that takes one (e.g. a renderer's budget)."""
    return int(scene_seed_sequence(master_seed, index, stream).generate_state(1, np.uint32)[0])
