"""Deterministic random streams drawn from the episode seed.

Every random draw of an episode comes from a counter-based generator (Philox) keyed by
``(seed, stream)`` and positioned at a counter built from the tick and other indices,
so results never depend on what ran before in the process or on evaluation order.
"""

from __future__ import annotations

import math

import numpy as np

STREAM_LAYOUT = 1
STREAM_AGENT_GOALS = 2
STREAM_LIDAR = 3
STREAM_DETECTOR = 4
STREAM_IMU = 5
STREAM_ODOMETRY = 6
STREAM_ORCA = 7
STREAM_IMU_BIAS = 8
STREAM_GOAL_CANDIDATES = 9
STREAM_DAGGER = 10
STREAM_LIDAR_FAULT = 11
STREAM_DETECTOR_FAULT = 12
STREAM_FLEET = 13

_MASK = (1 << 64) - 1
#: Seeds are integers in [0, MAX_SEED): below 2^63 no two accepted seeds share a generator
#: key (a key word holds 64 bits), and every seed + episode offset in an evaluation fits.
MAX_SEED = 1 << 63


def seed_problem(seed: object) -> str | None:
    """Why ``seed`` is not a valid episode seed (an integer in [0, 2^63)), or None if it is.

    Booleans and floats are refused rather than truncated (``1.5`` is not seed 1)."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        return f"expected an integer in [0, 2^63), got {type(seed).__name__} {str(seed)[:40]!s}"
    if not 0 <= int(seed) < MAX_SEED:
        return f"expected an integer in [0, 2^63), got {str(int(seed))[:40]}"
    return None


def _counter(keys: tuple[int, ...]) -> list[int]:
    # Word 0 is the generator's own block counter, which advances as draws are made; keys
    # there would make the draws at key k + 1 a shifted copy of those at k. Keys take words 1-3.
    if len(keys) > 3:
        raise ValueError("at most 3 counter keys")
    return [0] + [int(k) & _MASK for k in keys] + [0] * (3 - len(keys))


def episode_rng(seed: int, stream: int, *keys: int) -> np.random.Generator:
    """A fresh generator for ``(seed, stream, *keys)``; the same keys give the same draws."""
    return np.random.Generator(
        np.random.Philox(key=[int(seed) & _MASK, int(stream)], counter=_counter(keys))
    )


class CounterRng:
    """Reusable form of ``episode_rng`` for hot paths.

    ``at(*keys)`` repositions one Philox generator at the counter of ``keys`` and returns
    it; its draws equal ``episode_rng(seed, stream, *keys)``'s. Nothing carries over
    between calls, so holding this object on a system keeps results a function of the
    Context alone (docs/design.md, determinism), while saving the ~20 µs of building a generator.
    """

    def __init__(self, seed: int, stream: int) -> None:
        self._bits = np.random.Philox(key=[int(seed) & _MASK, int(stream)])
        self._gen = np.random.Generator(self._bits)
        self._state = self._bits.state

    def at(self, *keys: int) -> np.random.Generator:
        """The generator positioned at ``keys`` (e.g. the tick index)."""
        st = self._state
        st["state"]["counter"][:] = _counter(keys)
        st["buffer_pos"] = 4
        st["has_uint32"] = 0
        st["uinteger"] = 0
        self._bits.state = st
        return self._gen


def tick_of(time: float, dt: float) -> int:
    """Index of the latest control tick at or before ``time`` for period ``dt``: the one
    tick-index rule of the package (noise draws, held state, the tick a system is in).

    A zero-order hold: evaluated between ticks it gives the last tick, never a step ahead;
    ``1e-6`` of a period absorbs the rounding of ``k · dt`` in the simulator's clock.
    """
    return int(math.floor(time / dt + 1e-6))
