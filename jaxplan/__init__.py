"""jaxplan: JAX-vectorised actor-critic decision-making and trajectory planning.

Importing the package registers the Gymnasium id ``"jaxplan/Traffic-v0"`` when gymnasium is
installed (:mod:`jaxplan.registration`).
"""

from jaxplan import registration as _registration

_registration.register()
