"""Random numbers for the 100 Hz loop drawn ahead in blocks: the same numbers, in the same order.

One numpy Generator call for one or two numbers cost 40-60 us of the loop thread's CPU after its
10 ms sleep (the Cython call path, the generator's lock and a new array, all cold), two such calls
a step. A Generator method fills its output from the bit generator element by element in C order,
so one block of n draws is the stream of n single draws: rng.standard_normal((128, 2)) is 128
calls of rng.standard_normal(2), and rng.uniform(low, high, n) is low + (high - low) *
rng.random(n), element by element in doubles.

A generator handed to these must not be drawn from anywhere else: the block already taken would
put that draw out of order.
"""
from __future__ import annotations

import math

import numpy as np

BLOCK = 256


class DrawnAhead:
    """draw(n) -> n draws (e.g. rng.standard_normal), taken from blocks of `block` drawn ahead."""

    def __init__(self, draw, block: int = BLOCK):
        self._draw, self._block = draw, block
        self._left: list[float] = []         # the draws not yet taken, the next one last

    def take(self, n: int) -> list[float]:
        left = self._left
        while len(left) < n:
            left[:0] = self._draw(self._block).tolist()[::-1]
        return [left.pop() for _ in range(n)]


class UniformAhead:
    """Generator.uniform(low, high, size) for float low and high (what Algorithm 1's step draws)."""

    def __init__(self, rng: np.random.Generator, block: int = BLOCK):
        self._unit = DrawnAhead(rng.random, block)

    def uniform(self, low: float = 0.0, high: float = 1.0, size=None):
        shape = () if size is None else (size,) if isinstance(size, int) else tuple(size)
        span = high - low
        vals = [low + span * u for u in self._unit.take(math.prod(shape))]
        return vals[0] if size is None else np.array(vals, dtype=np.float64).reshape(shape)
