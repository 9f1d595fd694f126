"""Train the lane-keep network alone (phase 1 of the modular schedule, lane changes off)."""

from jaxplan.config import load_base

__all__ = ["get_config"]


def get_config():
    c = load_base("default")
    c.train.phases = ("lane_keep",)  # only the lane-keep network [-]
    return c
