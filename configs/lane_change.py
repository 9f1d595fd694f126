"""Re-exports the packaged config ``jaxplan/configs/lane_change.py`` (the file to edit).

Kept so that ``--config=configs/lane_change.py`` works from a checkout; ``--config=lane_change``
works anywhere.
"""

from jaxplan.configs.lane_change import get_config

__all__ = ["get_config"]
