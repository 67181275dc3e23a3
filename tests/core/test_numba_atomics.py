"""The LLVM atomics the parallel mapper relies on, under real thread contention."""
import numba
import numpy as np
from numba import njit, prange

from mapqual.core.atomics import atomic_add, atomic_cas, atomic_load, atomic_or, atomic_store


@njit(parallel=True)
def _hammer(n, counter, bits, owner, flag):
    for i in prange(n):
        atomic_add(counter, (0,), 1)
        atomic_or(bits, (i % 3, 0), np.uint64(1) << np.uint64(i % 64))
        if atomic_cas(owner, (i % 50,), -1, i) == -1:  # first claimer of each of 50 cells
            atomic_add(counter, (1,), 1)
        if i == n // 2:
            atomic_store(flag, (0,), 7)
    return atomic_load(counter, (0,))


def test_atomics_under_contention():
    threads = numba.get_num_threads()
    n = 200_000
    counter = np.zeros(2, np.int64)
    bits = np.zeros((3, 1), np.uint64)
    owner = np.full(50, -1, np.int64)
    flag = np.zeros(1, np.int64)
    with numba.parallel_chunksize(1):  # interleave the threads as much as possible
        total = _hammer(n, counter, bits, owner, flag)
    assert total == n and counter[0] == n
    assert counter[1] == 50 and np.all(owner >= 0) and np.all(owner % 50 == np.arange(50))
    expected = [0, 0, 0]
    for i in range(n):
        expected[i % 3] |= 1 << (i % 64)
    assert [int(b) for b in bits[:, 0]] == expected
    assert flag[0] == 7
    assert threads >= 1
