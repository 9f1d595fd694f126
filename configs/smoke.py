"""Re-exports the packaged config ``jaxplan/configs/smoke.py`` (the file to edit).

Kept so that ``--config=configs/smoke.py`` works from a checkout; ``--config=smoke`` works
anywhere.
"""

from jaxplan.configs.smoke import get_config

__all__ = ["get_config"]
