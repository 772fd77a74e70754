"""``-j N``: bake tasks in N spawned worker processes on this machine.

Each worker is a long-lived spawned process fed one task at a time over a pipe, so
the parent always knows which task a worker holds.  A worker that dies (an OOM
kill, a segfault, ``kill -9``) fails exactly the task it held, with the cause, and
is replaced for the remaining tasks.  Workers die with the parent: on Linux they
ask the kernel for SIGKILL when the parent exits (``PR_SET_PDEATHSIG``), and they
also exit when the pipe to the parent closes; SIGINT or SIGTERM of the parent
kills them before the parent exits.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
from multiprocessing.connection import wait

PR_SET_PDEATHSIG = 1


def _die_with_parent(parent_pid: int) -> None:
    if sys.platform.startswith("linux"):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent died before the request took effect
        os._exit(1)


def _worker_main(connection, parent_pid: int, threads: int, run_task, setup=None) -> None:
    _die_with_parent(parent_pid)
    os.environ["NUMBA_NUM_THREADS"] = str(threads)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides; a terminal ^C reaches the group
    if setup is not None:
        setup[0](*setup[1:])
    while True:
        try:
            task = connection.recv()
        except (EOFError, OSError):
            return
        if task is None:
            return
        key, args = task
        connection.send((key, run_task(*args)))


def _describe_death(exitcode) -> str:
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        hint = " (killed: out of memory, or by a user)" if -exitcode == signal.SIGKILL else ""
        return f"worker process died from {name}{hint}"
    return f"worker process exited with code {exitcode}"


class _Interrupted(BaseException):
    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


def run_tasks(tasks, run_task, *, jobs: int, on_result, worker_setup=None) -> None:
    """Run ``run_task(*args)`` for every ``(key, args)`` in N worker processes.

    Parameters
    ----------
    tasks : list of (hashable, tuple)
        Task keys and the arguments (picklable) of ``run_task``.
    run_task : callable
        A module-level function returning a picklable result, never raising.
    jobs : int
        Worker processes; numba's threads are split between them.
    on_result : callable
        ``on_result(key, result)`` in the parent, in completion order.  A task whose
        worker died gets ``{"ok": False, "error": "worker process died ..."}``.
    worker_setup : tuple, optional
        ``(function, *args)``, picklable (args may be the spawn context's shared values):
        ``function(*args)`` runs in each worker before its first task.

    Raises
    ------
    KeyboardInterrupt
        On SIGINT or SIGTERM of the parent, after every worker is killed.
    """
    context = multiprocessing.get_context("spawn")
    threads = max(1, (os.cpu_count() or 1) // jobs)
    pending = list(reversed(tasks))
    workers = {}  # connection -> [process, key or None]

    def start_worker():
        parent_end, child_end = context.Pipe()
        process = context.Process(target=_worker_main, args=(child_end, os.getpid(), threads, run_task, worker_setup),
                                  daemon=True)
        process.start()
        child_end.close()
        workers[parent_end] = [process, None]

    def feed(connection):
        workers[connection][1] = None
        while pending:
            task = pending.pop()
            try:
                connection.send(task)
            except OSError:  # the worker died between its last result and this task
                pending.append(task)
                process = workers.pop(connection)[0]
                process.kill()
                process.join()
                start_worker()
                connection = list(workers)[-1]
                continue
            workers[connection][1] = task[0]
            return

    def interrupt(signum, frame):
        raise _Interrupted(signum)

    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, interrupt) if main_thread else None
    try:
        for _ in range(min(jobs, len(tasks))):
            start_worker()
        for connection in list(workers):
            feed(connection)
        while any(key is not None for _, key in workers.values()):
            busy = {c: w for c, w in workers.items() if w[1] is not None}
            ready = wait(list(busy) + [w[0].sentinel for w in busy.values()])
            for connection, (process, key) in busy.items():
                if connection in ready:
                    try:
                        done_key, result = connection.recv()
                    except (EOFError, OSError):
                        done_key, result = key, None
                    if result is not None:
                        workers[connection][1] = None
                        on_result(done_key, result)
                        feed(connection)
                        continue
                elif process.sentinel not in ready:
                    continue
                process.join()
                connection.close()
                del workers[connection]
                on_result(key, {"ok": False, "error": _describe_death(process.exitcode)})
                if pending:
                    start_worker()
                    feed(list(workers)[-1])
    except (_Interrupted, KeyboardInterrupt):
        for process, _ in workers.values():
            process.kill()
        for process, _ in workers.values():
            process.join()
        raise KeyboardInterrupt from None
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
        for connection, (process, _) in workers.items():
            if process.is_alive():
                try:
                    connection.send(None)
                except OSError:
                    pass
        for process, _ in workers.values():
            process.join(timeout=5)
            if process.is_alive():
                process.kill()
