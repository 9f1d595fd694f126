"""The paper's literal setup: Table 1, C_s = 3, the quartics as printed, absolute lane actions.

What it keeps from the paper (docs/paper_notes.md says what each default departs from and why):

* eq. 7 read as the first build did (end speed of uniform acceleration to the end station, so
  every speed quartic starts at zero acceleration) and eq. 9's grid over [d_e, a_e] (with
  C_s = 3 the middle candidate decelerates at 0.5 m/s^2), no emergency candidate;
* path candidate i is lane i (absolute lane actions);
* a_n from the path's curvature in the road frame only (eq. 5), no lateral comfort term, no
  feasibility masks, straight training roads.

The traffic (careful scenes), the reward's other choices and the learner are the defaults'.
"""

from jaxplan.config import load_base


def get_config():
    c = load_base("default")
    c.candidates.speed_profile = "paper"  # eq. 7 as the first build read it [-]
    c.candidates.speed_grid = "paper"  # eq. 9: linspace over [d_e, a_e] [-]
    c.candidates.emergency = False  # no -d_m candidate [-]
    c.candidates.lane_actions = "absolute"  # path i = lane i [-]
    c.candidates.max_lat_accel = 1e6  # no feasibility masks [m/s^2]
    c.env.road_curvature = False  # a_n of eq. 5 in the road frame only [-]
    c.env.curve_prob = 0.0  # straight training roads [-]
    c.reward.comfort_lat_accel = 0.0  # eq. 25 only [-]
    return c
