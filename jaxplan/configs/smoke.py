"""A tiny config for smoke tests and CI: small batch, few updates, fast compile."""

from jaxplan.config import load_base

__all__ = ["get_config"]


def get_config():
    c = load_base("default")
    c.train.num_envs = 32  # parallel scenarios [-]
    c.train.num_steps = 5  # decisions per rollout [-]
    c.train.total_env_steps = 3_200  # decisions per phase [-]
    c.train.lc_env_steps = 0  # the lane-change phase as long as the others [-]
    c.train.updates_per_chunk = 5  # updates per jitted chunk [-]
    c.train.hidden = (32, 32, 32)  # smaller networks than Fig. 5 for speed [-]
    c.env.num_vehicles = 6  # other vehicles [-]
    c.env.ring_length = 240.0  # ring period [m]
    return c
