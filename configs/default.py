"""Re-exports the packaged config ``jaxplan/configs/default.py`` (the file to edit).

Kept so that ``--config=configs/default.py`` works from a checkout; ``--config=default`` works
anywhere.
"""

from jaxplan.configs.default import get_config

__all__ = ["get_config"]
