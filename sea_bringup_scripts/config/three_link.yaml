# A three-link planar SEA arm (the paper's N-joint extension, section 2): shoulder, elbow and
# wrist, each driven through a series spring. Not from the paper; plausible values for a
# table-size arm, chosen so that each joint's spring deflects 0.03-0.18 rad under gravity with
# the arm horizontal (q = 0):
#   links 0.30 / 0.25 / 0.20 m, aluminium-tube links with their motors' reduction stages:
#   masses 2.0 / 1.5 / 0.8 kg, centres of mass mid-link, inertias m l^2 / 12 (rods);
#   springs 80 / 50 / 25 N m/rad (stiffer at the shoulder, which carries the most);
#   rotor inertias reflected to the joint 0.020 / 0.015 / 0.010 kg m^2.
# Holding the arm horizontal takes G(0) = [14.3, 4.6, 0.8] N m. Trajectory: every joint moves
# at once along its own 2-1-2 profile (docs/model.md conventions), then holds.
# Units: kg, m, kg m^2, N m/rad, m/s^2, rad, s, 1/s, N m. Gains: the paper arm's
# (paper.yaml); checked offline on this arm, exact model and +-20 % error, for all three
# controllers (docs/robustness.md): `sea sim --config three_link.yaml --controller adaptive`.
plant_node:
  ros__parameters:
    link_mass: [2.0, 1.5, 0.8]
    link_length: [0.3, 0.25, 0.2]
    link_com: [0.15, 0.125, 0.1]
    link_inertia: [0.015, 0.0078, 0.0027]
    spring_stiffness: [80.0, 50.0, 25.0]
    motor_inertia: [0.02, 0.015, 0.01]
    gravity: 9.81
    initial_position: [0.0, 0.0, 0.0]
    sample_period: 0.001
    substeps: 1

trajectory_node:
  ros__parameters:
    profile: lspb
    start_position: [0.0, 0.0, 0.0]
    goal_position: [1.2, -0.8, 1.0]
    t_accel: 2.0
    t_cruise: 1.0
    t_decel: 2.0
    t_start: 0.0
    sample_period: 0.001

dsc_node:
  ros__parameters:
    control_period: 0.001
    nominal:
      link_mass: [2.0, 1.5, 0.8]
      link_length: [0.3, 0.25, 0.2]
      link_com: [0.15, 0.125, 0.1]
      link_inertia: [0.015, 0.0078, 0.0027]
      spring_stiffness: [80.0, 50.0, 25.0]
      motor_inertia: [0.02, 0.015, 0.01]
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

bc_node:
  ros__parameters:
    control_period: 0.001
    nominal:
      link_mass: [2.0, 1.5, 0.8]
      link_length: [0.3, 0.25, 0.2]
      link_com: [0.15, 0.125, 0.1]
      link_inertia: [0.015, 0.0078, 0.0027]
      spring_stiffness: [80.0, 50.0, 25.0]
      motor_inertia: [0.02, 0.015, 0.01]
      gravity: 9.81
    c1: 180.0
    c2: 170.0
    c3: 36.0
    c4: 215.0
    delta_q: 0.2
    delta_theta: 0.1
    robust: tanh
    boundary_width: 0.5

adaptive_dsc_node:
  ros__parameters:
    control_period: 0.001
    nominal:
      link_mass: [2.0, 1.5, 0.8]
      link_length: [0.3, 0.25, 0.2]
      link_com: [0.15, 0.125, 0.1]
      link_inertia: [0.015, 0.0078, 0.0027]
      spring_stiffness: [80.0, 50.0, 25.0]
      motor_inertia: [0.02, 0.015, 0.01]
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
