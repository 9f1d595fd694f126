"""Re-exports the packaged config ``jaxplan/configs/paper.py`` (the file to edit).

Kept so that ``--config=configs/paper.py`` works from a checkout; ``--config=paper`` works
anywhere.
"""

from jaxplan.configs.paper import get_config

__all__ = ["get_config"]
