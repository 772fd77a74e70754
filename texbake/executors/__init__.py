"""Executors: run planned bake tasks and hand back reports (``local`` for ``-j N``, ``dask`` for
``--scheduler``)."""


def cluster_executor(scheduler, connect_timeout: float, dry_run: bool = False, notify=None, explain=None):
    """The executor ``bake_scene`` takes for ``--scheduler`` (a context manager), or a null
    context without one or for a dry run.  Connecting happens here, before the output
    folder or its lock exists, so an unreachable cluster writes nothing."""
    from contextlib import nullcontext

    if not scheduler or dry_run:
        return nullcontext()
    from .dask import DaskExecutor

    return DaskExecutor(scheduler, connect_timeout, notify=notify, explain=explain)
