"""Re-exports the packaged config ``jaxplan/configs/lane_keep.py`` (the file to edit).

Kept so that ``--config=configs/lane_keep.py`` works from a checkout; ``--config=lane_keep`` works
anywhere.
"""

from jaxplan.configs.lane_keep import get_config

__all__ = ["get_config"]
