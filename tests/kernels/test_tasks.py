"""run_tasks: every task once, in any thread count; errors reach the caller; forks get a pool."""

import os
import subprocess
import sys
import threading

import numpy as np
import pytest

from texbake.kernels import _tasks
from texbake.kernels._jit import claim, numba


@numba.njit(nogil=True)
def _count_visits(start, stop, visits):
    for task in range(start, stop):
        visits[task] += 1


@pytest.fixture(params=[1, 2, 3])
def threads(request):
    previous = numba.get_num_threads()
    numba.set_num_threads(min(request.param, numba.config.NUMBA_NUM_THREADS))
    yield request.param
    numba.set_num_threads(previous)


@pytest.mark.parametrize("count", [0, 1, 2, 5, 17, 1000])
@pytest.mark.parametrize("ranges_per_thread", [1, 8, 1000])
def test_every_task_runs_exactly_once(threads, count, ranges_per_thread):
    visits = np.zeros(count, np.int64)
    _tasks.run_tasks(_count_visits, count, visits, ranges_per_thread=ranges_per_thread)
    assert np.array_equal(visits, np.ones(count, np.int64))


@numba.njit(nogil=True)
def _claim_visits(start, stop, visits, takers, counter, thread):
    # (``thread`` is this thread's scratch: a number of its own)
    while True:
        task = claim(counter)
        if task >= stop:
            break
        visits[task] += 1
        takers[task] = thread[0]
        # uneven tasks, so that both threads take some
        x = 0.0
        for k in range(20000 * (task % 7)):
            x += k
        if x < 0.0:  # never: it keeps the loop
            visits[task] += 1


@pytest.mark.parametrize("count", [0, 1, 2, 5, 17, 1000])
def test_claimed_tasks_run_exactly_once_and_each_thread_calls_once(threads, count):
    """With ``claims`` the threads take tasks from one atomic counter: every task once, each
    thread's kernel called once, for all the tasks, and with two threads both take some."""
    visits = np.zeros(count, np.int64)
    takers = np.full(count, -1, np.int64)
    calls = []
    lock = threading.Lock()

    def scratch():
        with lock:
            calls.append(threading.get_ident())
            return (np.array([len(calls) - 1], np.int64),)

    _tasks.run_tasks(_claim_visits, count, visits, takers, scratch=scratch, claims=True)
    assert np.array_equal(visits, np.ones(count, np.int64))
    assert len(calls) == len(set(calls)) == min(numba.get_num_threads(), count)
    if count == 1000:
        # some 25 ms of tasks: every thread is up long before they run out
        assert set(takers.tolist()) == set(range(len(calls)))


def test_ranges_are_contiguous_and_cover_the_tasks(threads):
    seen = []
    lock = threading.Lock()

    def record(start, stop):
        with lock:
            seen.append((start, stop))

    _tasks.run_tasks(record, 101, ranges_per_thread=4)
    seen.sort()
    assert seen[0][0] == 0 and seen[-1][1] == 101
    assert all(a[1] == b[0] and a[0] < a[1] for a, b in zip(seen, seen[1:]))
    assert len(seen) == (1 if numba.get_num_threads() == 1 else min(101, 4 * numba.get_num_threads()))


def test_each_thread_gets_its_own_scratch_made_once(threads):
    made = []
    lock = threading.Lock()
    users = {}

    def scratch():
        array = np.zeros(1)
        with lock:
            made.append((threading.get_ident(), array))
        return (array,)

    def kernel(start, stop, label, work):
        # a range's arguments: the shared ones, then its thread's scratch, never another's
        assert label == "shared"
        with lock:
            users.setdefault(id(work), set()).add(threading.get_ident())
        work[0] += stop - start

    _tasks.run_tasks(kernel, 101, "shared", ranges_per_thread=8, scratch=scratch)
    makers = [ident for ident, _ in made]
    assert len(makers) == len(set(makers)) == min(numba.get_num_threads(), 101)
    assert all(len(idents) == 1 for idents in users.values())
    assert sum(array[0] for _, array in made) == 101


def test_a_kernel_error_reaches_the_caller_and_stops_the_rest(threads):
    ran = []

    def failing(start, stop):
        ran.append(start)
        if start <= 40 < stop:
            raise ZeroDivisionError("task 40")

    with pytest.raises(ZeroDivisionError, match="task 40"):
        _tasks.run_tasks(failing, 100, ranges_per_thread=50)
    # ranges still pending when the error was seen are not started
    assert len(ran) < 100


def test_a_forked_child_builds_its_own_pool():
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs two threads")
    script = (
        "import os, sys, numpy as np\n"
        "from texbake.kernels import _tasks\n"
        "from texbake.kernels._jit import numba\n"
        "@numba.njit(nogil=True)\n"
        "def _count_visits(start, stop, visits):\n"
        "    for task in range(start, stop):\n"
        "        visits[task] += 1\n"
        "visits = np.zeros(64, np.int64)\n"
        "_tasks.run_tasks(_count_visits, 64, visits)\n"  # the parent's pool now exists
        "pid = os.fork()\n"
        "if pid == 0:\n"
        "    child = np.zeros(64, np.int64)\n"
        "    _tasks.run_tasks(_count_visits, 64, child)\n"
        "    os._exit(0 if (child == 1).all() else 3)\n"
        "_, status = os.waitpid(pid, 0)\n"
        "sys.exit(os.waitstatus_to_exitcode(status))\n"
    )
    result = subprocess.run([sys.executable, "-c", script], timeout=60, capture_output=True, text=True,
                            env=dict(os.environ, NUMBA_NUM_THREADS="2"))
    assert result.returncode == 0, result.stderr
