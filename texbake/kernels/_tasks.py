"""Parallel loops: plain ``nogil`` kernels over task ranges, run on Python threads.

numba's ``parallel=True`` sends every ``prange`` loop through its parfor passes, and those
passes were a third of a cold ``texbake cube``'s compilation (29.6 s against 19.0 s with
serial loops, demo sky, 2-core machine).  A parallel kernel here is instead a serial loop
over tasks ``start <= task < stop``, compiled with ``nogil=True``; ``run_tasks`` hands task
ranges to a pool of threads.  Every task writes its own part of the output and nothing
else, so the bytes do not depend on the thread count or on which thread ran what.

The kernels are compiled with ``error_model="numpy"``, as numba compiled ``prange`` bodies:
no ZeroDivisionError test at every division, and the same bytes as before.  What the parfor
bodies also had and plain kernels cannot ask for is ``noalias``: kernels that accumulate into
an array while reading another (the sampled GGX estimator) run 10-15% slower for it.

The thread count is numba's (``NUMBA_NUM_THREADS``, ``numba.set_num_threads``), which is
what ``-j``, the executors and the bench already set.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ._jit import numba

__all__ = ["run_tasks", "RANGES_PER_THREAD", "UNEVEN_RANGES_PER_THREAD"]

#: Task ranges per thread, taken in turn by whichever thread is free: several, so a range
#: that takes longer (a tile with a sun in it) does not leave the other threads idle.
RANGES_PER_THREAD = 8
#: For tasks whose costs differ by orders of magnitude (GGX tiles near bright sources):
#: smaller ranges, so no thread waits long at the end.
UNEVEN_RANGES_PER_THREAD = 32

_POOLS: dict = {}
_POOLS_LOCK = threading.Lock()


def _pool(workers: int) -> ThreadPoolExecutor:
    """This process's pool of ``workers`` threads (a forked child builds its own: it
    inherits the parent's pool objects but none of their threads)."""
    key = (os.getpid(), workers)
    with _POOLS_LOCK:
        pool = _POOLS.get(key)
        if pool is None:
            pool = _POOLS[key] = ThreadPoolExecutor(workers, thread_name_prefix="texbake-kernel")
        return pool


def run_tasks(kernel, count: int, *args, ranges_per_thread: int = RANGES_PER_THREAD, scratch=None,
              claims: bool = False) -> None:
    """Run ``kernel(start, stop, *args)`` over ranges that cover tasks ``0 <= task < count``.

    Parameters
    ----------
    kernel : numba dispatcher
        Compiled with ``nogil=True``; it must touch only its own tasks' outputs.
    count : int
        Number of tasks.
    *args
        The kernel's remaining arguments, the same for every range.
    ranges_per_thread : int, optional
        How finely the tasks are cut: more ranges balance uneven tasks better, each costs
        one call from Python (a few microseconds).
    scratch : callable, optional
        Returns a tuple of arrays the kernel takes after ``args`` as working space: called
        once in each thread that runs ranges, so no two threads share one and the kernel
        allocates none (numba compiles an allocator for each array type a kernel makes).
    claims : bool, optional
        The kernel takes its tasks one at a time from a counter it is given after ``args``
        (``_jit.claim``), until ``stop``: each thread calls it once, for ``0`` to ``count``,
        where ranges cost one call from Python each (14 us of unboxing for the area filter's
        39 arguments) and are balanced only as finely as they are cut.

    Notes
    -----
    With one thread (or one task) the kernel runs once, in the calling thread.  Otherwise
    the calling thread and ``threads - 1`` pool threads take ranges in turn until none is
    left; a kernel's exception reaches the caller once every thread has stopped.
    """
    count = int(count)
    if count <= 0:
        return
    threads = min(numba.get_num_threads(), count)
    if claims:
        args = args + (np.zeros(1, np.int64),)
    if threads <= 1:
        kernel(0, count, *args, *(scratch() if scratch is not None else ()))
        return
    # with claims each thread's one call spans every task: the kernel takes them from the counter
    ranges = threads if claims else min(count, threads * max(1, int(ranges_per_thread)))
    bounds = [(0, count) if claims else (count * k // ranges, count * (k + 1) // ranges) for k in range(ranges)]
    pending = iter(range(ranges))
    failed = []

    def work():
        arguments = args + tuple(scratch()) if scratch is not None else args
        # next() on a range iterator is atomic under the GIL: each range is taken once
        for k in pending:
            if failed:
                return
            try:
                kernel(*bounds[k], *arguments)
            except BaseException as error:  # noqa: B902 - handed to the caller below
                failed.append(error)
                return

    helpers = [_pool(threads - 1).submit(work) for _ in range(threads - 1)]
    work()
    for helper in helpers:
        helper.result()
    if failed:
        raise failed[0]
