"""Suite-wide hooks: JAX's persistent compilation cache (see :mod:`jaxplan.runtime`).

Compiled programs are stored in ``$JAXPLAN_CACHE_DIR`` (default ``~/.cache/jaxplan/xla``) and
reused by the next run of the tests; ``JAXPLAN_CACHE_DIR=off`` runs without it.
"""

from __future__ import annotations


def pytest_configure(config):
    from jaxplan import runtime

    runtime.use_compilation_cache()
