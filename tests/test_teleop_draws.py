"""The teleop loop's draws taken ahead in blocks (teleop/draws.py) are the generator's own stream:
the same numbers in the same order, bit for bit, whatever the block size and the sizes asked."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from crazy_safegil.teleop.draws import DrawnAhead, UniformAhead

SEED = st.integers(0, 2**32 - 1)
BLOCK = st.integers(1, 300)


@settings(max_examples=40, deadline=None)
@given(seed=SEED, block=BLOCK, takes=st.lists(st.integers(0, 7), max_size=400))
def test_drawn_ahead_is_the_generators_stream(seed, block, takes):
    ahead = DrawnAhead(np.random.default_rng(seed).standard_normal, block)
    got = [v for n in takes for v in ahead.take(n)]
    ref = np.random.default_rng(seed)
    want = [v for n in takes for v in ref.standard_normal(n).tolist()]
    assert np.array_equal(got, want)
    assert all(type(v) is float for v in got)


@settings(max_examples=40, deadline=None)
@given(seed=SEED, block=BLOCK, high=st.floats(0.0, 1.0),
       sizes=st.lists(st.sampled_from([None, 1, 2, 3, (2, 2)]), max_size=300))
def test_uniform_ahead_is_generator_uniform(seed, block, high, sizes):
    # What Algorithm 1's step asks (SafeGILSource: uniform(0, dmax, size=B)), and scalars.
    ahead, ref = UniformAhead(np.random.default_rng(seed), block), np.random.default_rng(seed)
    for size in sizes:
        got, want = ahead.uniform(0.0, high, size=size), ref.uniform(0.0, high, size=size)
        assert type(got) is type(want) and np.shape(got) == np.shape(want)
        assert np.array_equal(got, want)
        if size is not None:
            assert got.dtype == want.dtype
