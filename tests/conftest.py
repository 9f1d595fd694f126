"""Suite-wide hooks: JAX's persistent compilation cache (see :mod:`jaxplan.runtime`).

Compiled programs are stored in ``$JAXPLAN_CACHE_DIR`` (default ``~/.cache/jaxplan/xla``) and
reused by the next run of the tests; ``JAXPLAN_CACHE_DIR=off`` runs without it.

The tests run on one host device unless they ask for more (``JAXPLAN_HOST_DEVICES=1`` for
``train.py``'s two-device default, in process and in the subprocesses they start).
"""

from __future__ import annotations


def pytest_configure(config):
    import os

    from jaxplan import runtime

    os.environ.setdefault(runtime.DEVICES_VAR, "1")
    runtime.use_compilation_cache()
