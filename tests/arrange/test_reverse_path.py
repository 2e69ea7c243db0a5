"""The way back along an executed joint path (recovery retraces what the arm did)."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tube_exec.cell_executor import reverse_path_to


def test_back_from_the_middle_of_a_segment_to_the_start():
    W = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)]
    assert reverse_path_to((1.0, 0.4), W) == [(1.0, 0.4), (1.0, 0.0), (0.0, 0.0)]


def test_at_the_start_there_is_nowhere_to_go():
    assert reverse_path_to((0.0, 0.0), [(0.0, 0.0), (1.0, 0.0)]) == [(0.0, 0.0)]


@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 8), k=st.integers(0, 6), t=st.floats(0.0, 1.0), seed=st.integers(0, 10_000))
def test_the_way_back_retraces_the_waypoints_in_reverse(n, k, t, seed):
    rng = np.random.default_rng(seed)
    W = np.cumsum(rng.uniform(0.05, 0.5, size=(n, 7)), axis=0)  # a path that never doubles back
    k = min(k, n - 2)
    q = W[k] + t * (W[k + 1] - W[k])  # somewhere on segment k
    back = reverse_path_to(q, W)
    assert np.allclose(back[0], q) and np.allclose(back[-1], W[0])
    # every later point is a waypoint, in decreasing order, none skipped
    idx = [int(np.argmin(np.linalg.norm(W - np.asarray(p), axis=1))) for p in back[1:]]
    assert idx == sorted(idx, reverse=True) and (not idx or idx[-1] == 0)
    assert all(b - a == -1 for a, b in zip(idx, idx[1:]))
