"""Executors: run planned bake tasks and hand back reports (``local`` for ``-j N``)."""
