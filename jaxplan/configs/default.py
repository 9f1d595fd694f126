"""Default configuration: Table 1 training on a 3-lane ring road, with the physically
right candidates, relative lane actions and careful traffic (configs/paper.py is the literal
reading; docs/paper_notes.md says why each default departs from it).

Every field has a one-line comment with its unit: here, or, for the fields that set
``EnvParams`` (``params.section``: dynamics, reward constants, road, traffic), in the table of
``jaxplan/params.py``, the one place of their defaults, units and rules.
``python -m jaxplan.config`` lists every key with its value and comment. Override any field
from the command line:
``python train.py --config=configs/default.py --config.train.num_envs=256``.
"""

import ml_collections

from jaxplan import params

__all__ = ["get_config"]


def get_config() -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.seed = 0  # PRNG seed of the run [-]

    # Trajectory candidates (paper section 2, Tables 1-2).
    c.candidates = ml_collections.ConfigDict(params.section("candidates"))  # EnvParams fields
    c.candidates.num_path = params.NUM_PATH  # C_p, path candidates (end lateral offsets, eq. 3) [-]
    c.candidates.num_speed = params.NUM_SPEED  # C_s, speed candidates (end stations, eq. 9) [-]
    c.candidates.horizon_steps = params.HORIZON_STEPS  # N_p, planning horizon in periods T_p [-]
    c.candidates.dt = params.PLANNING_PERIOD  # T_p, planning period [s]
    c.candidates.speed_profile = params.SPEED_PROFILE  # eq. 7 reading: start_accel or paper [-]
    c.candidates.speed_grid = params.SPEED_GRID  # centred (odd C_s holds speed) or paper [-]
    c.candidates.emergency = params.EMERGENCY  # one more speed candidate, at reward.max_decel [-]
    c.candidates.lane_actions = params.LANE_ACTIONS  # path i = lane offset i - (C_p-1)/2 [-]

    # Road and traffic (section 3.2; the environment of the training runs).
    c.env = ml_collections.ConfigDict(params.section("env"))  # EnvParams fields
    c.env.min_lanes = 2  # training scenes draw their lane count from [min_lanes, num_lanes] [-]
    c.env.decision_steps = params.DECISION_STEPS  # T_d / T_p, periods per decision (0.5 s) [-]
    c.env.horizon = params.EPISODE_SECONDS  # H_d, episode length before truncation [s]
    c.env.v_ref_lo = 7.0  # training scenes draw v_ref uniformly from [v_ref_lo, v_ref_hi] [m/s]
    c.env.v_ref_hi = 16.0  # upper bound of that draw [m/s]
    c.env.density_lo = 0.25  # training scenes keep U[density_lo, 1] of env.num_vehicles [-]
    c.env.curve_prob = 0.5  # chance that a training road has bends (else straight) [-]
    c.env.min_radius = 40.0  # sharpest bend of a training road (radius) [m]
    c.env.lane_change_check = params.LANE_CHANGE_CHECK  # mask changes without eq. 22's gaps [-]
    c.env.walker_shield = params.WALKER_SHIELD  # mask candidates that hit a walker; off [-]

    # Reward (eqs. 21-25).
    c.reward = ml_collections.ConfigDict(params.section("reward"))  # EnvParams fields
    c.reward.style_lo = 0.1  # training samples lambda_e, lambda_c uniformly from [lo, hi] [-]
    c.reward.style_hi = 0.9  # upper bound of that draw [-]
    c.reward.sample_styles = True  # train style-conditioned networks over sampled weights [-]
    c.reward.split = params.REWARD_SPLIT  # per-network rewards: paper, full, lc_full, modular [-]

    # Learner: A2C (Algorithm 1, Table 1) or PPO.
    c.train = ml_collections.ConfigDict()
    c.train.algo = "ppo"  # a2c (Algorithm 1) or ppo (clipped surrogate, GAE) [-]
    # Sharded over jax.devices(), so a multiple of their count: train.py runs on one host device
    # on a CPU-only machine unless JAXPLAN_HOST_DEVICES=N asks for N (jaxplan/runtime.py; two
    # measured slower for training on 2 cores, BENCHMARKS.md).
    c.train.num_envs = 1024  # parallel scenarios, sharded over jax.devices() [-]
    c.train.num_steps = 10  # N_d, decisions per rollout before each update [-]
    c.train.total_env_steps = 2_000_000  # decisions per network (phase) [-]
    c.train.lc_env_steps = 6_000_000  # decisions of the lane-change phase (0: the above) [-]
    # plateau_window > 0: a phase stops before its length once its reward has plateaued (the
    # mean of its last window of chunks is within one standard error of the window before;
    # experiment.plateaued) and the lengths above are caps. Off in the default until three seeds
    # show that the shorter phases drive as well (docs/experiments/plateau_and_seeds.md).
    c.train.plateau_window = 0  # chunks per window of that test; 0: every phase to its cap [-]
    c.train.actor_lr = 1e-3  # alpha, actor learning rate (Adam) [-]
    c.train.critic_lr = 1e-3  # beta, critic learning rate (Adam) [-]
    c.train.lr_schedule = "constant"  # constant, or linear decay to 0 over the phase [-]
    c.train.gamma = 0.9  # discount factor [-]
    # docs/experiments/lc_gamma.md: why the lane-change head looks further ahead.
    c.train.lc_gamma = 0.97  # the lane-change head's discount (-1: train.gamma) [-]
    c.train.gae_lambda = 0.95  # GAE lambda (ppo) [-]
    c.train.clip_eps = 0.2  # PPO clip range of the probability ratio [-]
    c.train.num_epochs = 4  # PPO epochs over each rollout [-]
    c.train.num_minibatches = 4  # PPO minibatches per epoch [-]
    c.train.normalize_advantages = True  # advantages to zero mean, unit std per update [-]
    c.train.entropy_coef = 0.01  # entropy bonus on the actor loss at the phase's start [-]
    c.train.entropy_coef_end = 0.01  # ... annealed linearly to this at the phase's end [-]
    c.train.entropy_floor = 0.05  # warn when H / log(valid actions) falls below this [-]
    c.train.max_grad_norm = 1.0  # global gradient-norm clip; 0 disables [-]
    c.train.hidden = (100, 100, 100)  # hidden units of every actor and critic (Fig. 5) [-]
    c.train.phases = ("lane_keep", "lane_change")  # lane_keep, lane_change, joint, in order [-]
    c.train.updates_per_chunk = 10  # updates per jitted chunk (progress, log, checkpoint) [-]
    c.train.num_seeds = 1  # seeds trained at once (jax.vmap), each on train.num_envs scenes [-]
    c.train.keep_checkpoints = 3  # checkpoints kept in the workdir [-]
    c.train.lc_estimator = "branch"  # lane-change gradient: sampled path, or branch (all) [-]
    c.train.lc_temperature = 0.1  # branch: the policy's target is softmax(Q / this) [return]
    c.train.lc_branch_policy = "greedy"  # branch: lane-change policy after the first decision [-]
    c.train.init_params = ""  # params.msgpack to start the first phase from ("": fresh) [-]
    return c
