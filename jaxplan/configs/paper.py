"""The paper's literal setup: Table 1, C_s = 3, the quartics as printed, absolute lane actions.

What it keeps from the paper (docs/paper_notes.md says what each default departs from and why):

* eq. 7 read as the first build did (end speed of uniform acceleration to the end station, so
  every speed quartic starts at zero acceleration) and eq. 9's grid over [d_e, a_e] (with
  C_s = 3 the middle candidate decelerates at 0.5 m/s^2), no emergency candidate;
* path candidate i is lane i (absolute lane actions);
* a_n from the path's curvature in the road frame only (eq. 5), no lateral comfort term, no
  feasibility masks, straight training roads.

* the paper's reward split (lane changing gets F + lambda_c C) and Algorithm 1's A2C with the
  sampled path's policy gradient for both networks.

It trains on the first build's scenes (every scene at ``env.num_vehicles``, 5% of the cars
parked, no obstacle scene); the traffic model (careful scenes) and the reward's other choices are
the defaults'.
"""

from jaxplan.config import load_base

__all__ = ["get_config"]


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
    c.reward.split = "paper"  # lane keeping F + lambda_e E, lane changing F + lambda_c C [-]
    c.reward.jump_weight = 0.0  # no boundary-jump cost (eq. 21 only) [-]
    c.train.algo = "a2c"  # Algorithm 1 [-]
    c.train.normalize_advantages = False  # Algorithm 1: raw advantages [-]
    c.train.lc_estimator = "sampled"  # Algorithm 1's gradient from the sampled path [-]
    c.train.lc_branch_policy = "sample"  # (read by the branch estimator only) [-]
    c.train.lc_env_steps = 0  # every phase train.total_env_steps decisions [-]
    c.train.plateau_window = 0  # Algorithm 1 runs its phases to their length [-]
    c.train.lc_gamma = -1.0  # Table 1's one discount, train.gamma = 0.9, for both networks [-]
    c.env.density_lo = 1.0  # every training scene at env.num_vehicles [-]
    c.env.parked_prob = 0.05  # 5% of the training cars parked [-]
    c.env.obstacle_prob = 0.0  # no obstacle scenes [-]
    c.env.walker_lane_prob = 0.0  # walkers on the footway only [-]
    c.env.lane_change_check = False  # the networks may pick any path to an existing lane [-]
    c.env.walker_shield = False  # nor is a candidate hidden for the walkers [-]
    return c
