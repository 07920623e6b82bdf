# The paper's two-link SEA arm (Table 1), its 2-1-2 trajectory and the three controllers, with
# the controllers' nominal model equal to the plant (section 4.1, "no parameter error").
# A ROS 2 parameter file: `--ros-args --params-file paper.yaml`; `sea sim` reads it too.
# Units: kg, m, kg m^2, N m/rad, m/s^2, rad, s, 1/s, N m. DSC-BC and BC: the gains `sea tune`
# found (issue 13; how, and what they reach: docs/paper_reproduction.md "How the gains were
# chosen"); the adaptive DSC-BC: the earlier hand-tuned chain.
plant_node:
  ros__parameters:
    link_mass: [2.35, 1.53]
    link_length: [0.25, 0.25]
    link_com: [0.125, 0.125]
    link_inertia: [0.0, 0.0]
    spring_stiffness: [40.0, 30.0]
    motor_inertia: [0.0185, 0.0185]
    gravity: 9.81
    initial_position: [0.0, 0.0]
    sample_period: 0.001
    substeps: 1
    # The plant's own torque limits (docs/safety.md), set above the peaks of every paper run
    # (BC with +20 % error: 261 N m, 339 000 N m/s) so that `sea sim`, which has none, and a
    # lockstep run stay the same experiment. The node's defaults (20 N m, 5000 N m/s) are for
    # a real motor; they would clip the BC runs.
    torque_limit: 300.0
    torque_rate_limit: 400000.0

trajectory_node:
  ros__parameters:
    profile: lspb
    start_position: [0.0, 0.0]
    goal_position: [2.4, 2.6]
    t_accel: 2.0
    t_cruise: 1.0
    t_decel: 2.0
    t_start: 0.0
    sample_period: 0.001

dsc_node:
  ros__parameters:
    control_period: 0.001
    # Command limits high enough for this controller's paper runs (DSC-BC at +-50 % peaks at
    # 63 N m, 51 000 N m/s), so that sea run and sea sim stay the same experiment.
    torque_limit: 150.0
    torque_rate_limit: 100000.0
    nominal:
      link_mass: [2.35, 1.53]
      link_length: [0.25, 0.25]
      link_com: [0.125, 0.125]
      link_inertia: [0.0, 0.0]
      spring_stiffness: [40.0, 30.0]
      motor_inertia: [0.0185, 0.0185]
      gravity: 9.81
    # Gains of `sea tune` (docs/paper_reproduction.md, "How the gains were chosen"): DSC-BC,
    # 32 random nominal models at +-50 % per parameter, seed 7, 200 trials; trial 175, the
    # best of those that meet every single-run target of issue 13 (rounded to 4 digits); a
    # second tune with those targets in its objective (300 trials) found none better.
    c1: 117.8
    c2: 139.1
    c3: 28.05
    c4: 914.9
    tau1: 0.01572
    tau2: 0.002154
    tau3: 0.001104
    # The paper's start Fi(0) = Fib(0) (eq. 11): its figures are this file's. The nodes'
    # default, lagged, makes a restart mid-motion bumpless (docs/safety.md).
    filter_start: input
    delta_q: 0.5068
    delta_theta: 0.03407
    robust: tanh
    boundary_width: 1.126

bc_node:
  ros__parameters:
    control_period: 0.001
    # Command limits high enough for every paper run (BC at +20 % peaks at 261 N m,
    # 339 000 N m/s), so that sea run and sea sim stay the same experiment.
    torque_limit: 300.0
    torque_rate_limit: 400000.0
    nominal:
      link_mass: [2.35, 1.53]
      link_length: [0.25, 0.25]
      link_com: [0.125, 0.125]
      link_inertia: [0.0, 0.0]
      spring_stiffness: [40.0, 30.0]
      motor_inertia: [0.0185, 0.0185]
      gravity: 9.81
    # The DSC-BC chain's c1..c4 and robust terms (the comparison isolates the filters).
    c1: 117.8
    c2: 139.1
    c3: 28.05
    c4: 914.9
    delta_q: 0.5068
    delta_theta: 0.03407
    robust: tanh
    boundary_width: 1.126

# The adaptive DSC-BC (docs/adaptive_dsc.md): a DSC-BC chain plus the adaptation (link side
# on, motor side off; tuning in docs/robustness.md). Its chain keeps the earlier hand-tuned
# gains (c = 180, 170, 36, 215), with which docs/robustness.md measured it; `sea tune
# --controller adaptive` searches its own.
adaptive_dsc_node:
  ros__parameters:
    control_period: 0.001
    # Command limits high enough for this controller's paper runs (peaks of 95 N m at +50 %),
    # so that sea run and sea sim stay the same experiment.
    torque_limit: 150.0
    torque_rate_limit: 100000.0
    nominal:
      link_mass: [2.35, 1.53]
      link_length: [0.25, 0.25]
      link_com: [0.125, 0.125]
      link_inertia: [0.0, 0.0]
      spring_stiffness: [40.0, 30.0]
      motor_inertia: [0.0185, 0.0185]
      gravity: 9.81
    c1: 180.0
    c2: 170.0
    c3: 36.0
    c4: 215.0
    tau1: 0.015
    tau2: 0.003
    tau3: 0.0017
    # The paper's start Fi(0) = Fib(0) (eq. 11): its figures are this file's. The nodes'
    # default, lagged, makes a restart mid-motion bumpless (docs/safety.md).
    filter_start: input
    delta_q: 0.2
    delta_theta: 0.1
    robust: tanh
    boundary_width: 0.5
    adapt_gain: 0.1
    adapt_gain_motor: 0.0
    ident_gain: 1000.0
    ident_bandwidth: 50.0
    adapt_bound: 0.6
