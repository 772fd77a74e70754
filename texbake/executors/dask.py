"""``--scheduler``: bake a scene's assets as tasks on a Dask distributed cluster.

No file system is shared with the workers.  The client reads each input and
sends its bytes once, as a task keyed by their SHA-256 (two assets reading the
same panorama send it once; a lost worker's copy is recomputed); a task bakes into a private folder on its worker
(:func:`texbake.pipeline.bake_detached`) and returns the files' bytes and its report;
the pipeline writes them with the same verified atomic writes and the same
manifest as a local run.  The scheduler reruns the task of a worker that dies.

``distributed`` is optional (``pip install 'texbake[cluster]'``); this module
imports it only when a cluster is asked for.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import logging
import os
import threading
import uuid
import warnings
from pathlib import Path

from ..errors import ConfigError, TexbakeError, EXIT_IO

INSTALL_HINT = "pip install 'texbake[cluster]'"
#: What ``--connect-timeout`` defaults to (seconds).
CONNECT_TIMEOUT = 10.0

#: One bake at a time per worker process: a worker started with several threads
#: would otherwise run two numba-parallel bakes at once, each with all the cores.
_BAKE_LOCK = threading.Lock()


class ClusterError(TexbakeError):
    """The cluster cannot be reached or was lost, or its workers cannot run this texbake (exit 4)."""

    exit_code = EXIT_IO


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise ConfigError(f"--scheduler needs Dask's distributed package: {INSTALL_HINT}") from None
    return distributed


def parse_scheduler(text: str) -> tuple:
    """``('local', N or None)`` for ``local[:N]``, else ``('address', text)``.

    Raises
    ------
    ConfigError
        For ``local:`` with anything but a positive worker count.
    """
    if text == "local" or text.startswith("local:"):
        count = text[len("local:"):] if ":" in text else ""
        if count and not (count.isdigit() and int(count) > 0):
            raise ConfigError(f"--scheduler {text}: expected local or local:N with N a positive worker count")
        return "local", int(count) if count else None
    return "address", text


def _input_bytes(payload: bytes) -> bytes:
    return payload


def _bake_on_worker(asset_type, spec, output, displacement_output, input_paths, outputs, texbake_version,
                    *payloads):
    from ..pipeline import bake_detached

    with _BAKE_LOCK:
        return bake_detached(asset_type, spec, output, displacement_output, dict(zip(input_paths, payloads)),
                             outputs, texbake_version)


class DaskExecutor:
    """Runs planned assets on a Dask cluster; a context manager that owns its client.

    Parameters
    ----------
    scheduler : str
        ``tcp://HOST:PORT`` of a running scheduler, or ``local[:N]`` for a
        ``LocalCluster`` of N worker processes (default: the core count) for this run.
    connect_timeout : float
        Seconds to reach the scheduler and see a worker before giving up.
    notify : callable, optional
        Called with one line for warnings.
    explain : callable, optional
        Called with one line for ``-v`` detail (the dashboard link).

    Raises
    ------
    ConfigError
        If ``distributed`` is not installed, or ``scheduler`` is malformed.
    ClusterError
        If the scheduler cannot be reached, has no worker within the timeout, or
        its workers run another texbake or numba version than this client.
    """

    def __init__(self, scheduler: str, connect_timeout: float = CONNECT_TIMEOUT, notify=None, explain=None):
        kind, value = parse_scheduler(scheduler)
        distributed = _import_distributed()
        self._notify = notify or (lambda line: None)
        self._explain = explain or (lambda line: None)
        self._cluster = None
        self.scheduler = scheduler
        if not explain:
            # the client's own warnings (a worker lost, a reconnect) would interleave
            # with the progress lines; texbake reports what they mean itself
            for name in ("distributed", "distributed.client", "distributed.worker", "distributed.scheduler",
                         "distributed.nanny", "distributed.core", "distributed.comm"):
                logging.getLogger(name).setLevel(logging.CRITICAL)
        if kind == "local":
            workers = value or os.cpu_count() or 1
            threads = max(1, (os.cpu_count() or 1) // workers)
            self._cluster = distributed.LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                silence_logs=logging.CRITICAL, env={"NUMBA_NUM_THREADS": str(threads)})
            address = self._cluster.scheduler_address
        else:
            address = value
        try:
            self.client = distributed.Client(address, timeout=connect_timeout, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            self.close()
            raise ClusterError(f"--scheduler {scheduler}: cannot reach the Dask scheduler within "
                               f"{connect_timeout:g} s ({type(exc).__name__})") from None
        except ValueError as exc:
            self.close()
            raise ConfigError(f"--scheduler {scheduler}: not a scheduler address ({exc})") from None
        try:
            self.client.wait_for_workers(1, timeout=connect_timeout)
        except (OSError, TimeoutError):
            self.close()
            raise ClusterError(f"--scheduler {scheduler}: the scheduler has no worker after {connect_timeout:g} s "
                               "(start some with: dask worker ADDRESS --nthreads 1)") from None
        self._check_workers()
        if self.client.dashboard_link:
            self._explain(f"texbake: Dask dashboard: {self.client.dashboard_link}")

    def _check_workers(self) -> None:
        from .. import __version__

        wanted = {"texbake": __version__, "numba": importlib.metadata.version("numba")}
        wrong = []
        for package, version in wanted.items():
            found = self.client.run(importlib.metadata.version, package, on_error="return")
            for worker, theirs in sorted(found.items()):
                if isinstance(theirs, BaseException):
                    wrong.append(f"{worker} has no {package}")
                elif theirs != version:
                    wrong.append(f"{worker} runs {package} {theirs}")
        if wrong:
            self.close()
            raise ClusterError(f"--scheduler {self.scheduler}: workers must run texbake {wanted['texbake']} and "
                               f"numba {wanted['numba']} like this client: {'; '.join(wrong)}")
        many = sorted(w for w, info in self.client.scheduler_info()["workers"].items() if info.get("nthreads", 1) > 1)
        if many:
            self._notify(f"texbake: note: {len(many)} worker(s) have several threads; each bakes one asset at a time "
                         "with all its cores (start workers with --nthreads 1)")

    def run(self, tasks, on_result) -> None:
        """Submit every task, report results in completion order.

        Parameters
        ----------
        tasks : list
            ``(name, (type, spec, output, displacement, inputs, outputs))``.
        on_result : callable
            ``on_result(name, result)`` with :func:`texbake.pipeline.bake_detached`'s
            result; a task that could not run gets ``{"ok": False, "error": ...}``.

        Raises
        ------
        ClusterError
            If the scheduler is lost; assets finished before are already reported.
        KeyboardInterrupt
            After cancelling every unfinished task on the cluster.
        """
        from collections import Counter

        from distributed import as_completed
        from distributed.client import FutureCancelledError

        from .. import __version__

        client = self.client
        # assets reading the same input next to each other, so its bytes are sent once
        # and released after its last reader; at most ``window`` assets in flight, so
        # neither this client nor the scheduler holds every input of a large scene
        queue = iter(sorted(tasks, key=lambda task: (tuple(task[1][4]), task[0])))
        uses = Counter(path for _, task in tasks for path in task[4])
        shipped = {}  # input path -> future of its bytes
        by_digest = {}  # content digest -> future of the bytes (two paths, one content)
        in_flight = {}  # future -> (asset name, its input paths)
        unfinished = len(tasks)
        run_id = uuid.uuid4().hex[:8]
        completed = as_completed([], loop=client.loop)
        window = 4

        def release(paths):
            for path in paths:
                uses[path] -= 1
                if uses[path] == 0 and path in shipped:
                    future = shipped.pop(path)
                    if all(other is not future for other in shipped.values()):
                        by_digest.pop(future.key[len("texbake-input-"):], None)

        def submit_more():
            nonlocal window, unfinished
            try:
                window = max(4, 2 * sum(client.nthreads().values()))
            except Exception:  # keep the last size; a lost scheduler shows up in the results
                pass
            while len(in_flight) < window:
                task = next(queue, None)
                if task is None:
                    return
                name, (asset_type, spec, output, displacement, inputs, outputs) = task
                try:
                    payloads = [self._ship(path, shipped, by_digest) for path in inputs]
                except OSError as exc:
                    release(inputs)
                    unfinished -= 1
                    on_result(name, {"ok": False, "error": f"{exc.filename}: cannot read input ({exc.strerror})"})
                    continue
                with warnings.catch_warnings():
                    # the bytes are meant to travel with the graph (see _ship)
                    warnings.filterwarnings("ignore", message="Sending large graph")
                    future = client.submit(_bake_on_worker, asset_type, spec, output, displacement, inputs,
                                           outputs, __version__, *payloads, key=f"texbake-{name}-{run_id}",
                                           pure=False)
                in_flight[future] = (name, inputs)
                completed.add(future)

        try:
            submit_more()
            for future in completed:
                name, inputs = in_flight.pop(future)
                try:
                    result = future.result()
                except Exception as exc:
                    # a scheduler going away surfaces as cancelled futures or as connection
                    # errors: neither is the asset's failure
                    if client.status != "running" or not self._scheduler_alive():
                        raise ClusterError(f"--scheduler {self.scheduler}: lost the Dask scheduler; "
                                           f"{unfinished} asset(s) did not finish (the manifest keeps those "
                                           "that did)") from None
                    if isinstance(exc, FutureCancelledError):
                        result = {"ok": False, "error": "cancelled on the cluster"}
                    else:
                        result = {"ok": False, "error": _describe_failure(exc)}
                future.release()
                release(inputs)
                unfinished -= 1
                on_result(name, result)
                submit_more()
        except BaseException:
            if in_flight:
                try:
                    client.cancel(list(in_flight), force=True)
                except Exception:  # the scheduler may be the thing that is gone
                    pass
            raise

    def _ship(self, path, shipped: dict, by_digest: dict):
        if path in shipped:
            return shipped[path]
        payload = Path(path).read_bytes()
        digest = hashlib.sha256(payload).hexdigest()
        if digest not in by_digest:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="Sending large graph")
                # a task that returns the bytes, not scattered data: scattered data lives
                # on one worker only and dies with it, cancelling every bake that reads
                # it; a task's result is recomputed (from the scheduler's copy) when its
                # worker dies
                by_digest[digest] = self.client.submit(_input_bytes, payload, key=f"texbake-input-{digest}")
        shipped[path] = by_digest[digest]
        return shipped[path]

    def _scheduler_alive(self) -> bool:
        """Whether the scheduler answers now (``scheduler_info`` would return a cached copy)."""
        if self.client.status != "running":
            return False
        try:
            self.client.sync(self.client.scheduler.identity, callback_timeout=2.0)
        except Exception:
            return False
        return self.client.status == "running"

    def close(self) -> None:
        """Close the client and the local cluster, if any."""
        client = getattr(self, "client", None)
        if client is not None:
            try:
                client.close(timeout=5)
            except Exception:
                pass
        if self._cluster is not None:
            try:
                self._cluster.close(timeout=10)
            except Exception:
                pass
            self._cluster = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _describe_failure(exc: BaseException) -> str:
    from distributed.scheduler import KilledWorker

    if isinstance(exc, KilledWorker):
        return ("its task killed every worker it ran on (out of memory, or killed by a user); the scheduler "
                "gave up after its allowed failures")
    return f"task failed on the cluster: {type(exc).__name__}: {exc}"
