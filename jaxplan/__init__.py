"""jaxplan: JAX-vectorised actor-critic decision-making and trajectory planning.

Importing the package registers the Gymnasium id ``"jaxplan/Traffic-v0"`` when gymnasium is
installed (:mod:`jaxplan.registration`). ``jaxplan.__version__`` is the installed
distribution's version (``0.1.0`` in a checkout that is not installed).
"""

from importlib import metadata as _metadata

from jaxplan import registration as _registration

__all__ = ["__version__"]

try:
    __version__: str = _metadata.version("jaxplan")
except _metadata.PackageNotFoundError:  # a checkout on sys.path, not installed
    __version__ = "0.1.0"

_registration.register()
