"""Train the lane-change network alone; speed from a lane-keep network trained first.

A lane-change phase needs a trained lane-keep network to decide the speed, so this config runs
both phases but spends most of the budget on the lane-change network.
"""

from jaxplan.config import load_base

__all__ = ["get_config"]


def get_config():
    c = load_base("default")
    c.train.phases = ("lane_keep", "lane_change")  # lane-keep first, then lane-change [-]
    c.train.total_env_steps = 1_000_000  # decisions per phase [-]
    return c
