# Robustness campaign (lie-regulator campaign config/campaign_inertia_gains.yaml): the
# paper's backstepping scenario (Section 5) in the sampled mode of the ROS node, with a
# true inertia up to 30 % off the controller's J = diag(2, 1.5, 1) on each axis and the
# internal-model gain k_I over 5 values.  Each of the 10 random inertia draws is crossed
# with the 5 gains (50 points); every point runs the same 200 initial attitudes, uniform
# on SO(3), for 200 s.  Keys and ranges: lie_regulator_ros/sim/campaign.py (CAMPAIGN_KEYS,
# METRIC_KEYS); the parameters are named like the params-file keys.
scenario: paper_so3_backstepping.yaml   # relative to this file
mode: sampled                           # the regulator at control_period, zero-order hold
duration: 200.0                         # s per trajectory
attitudes: 200                          # initial attitudes per point
random_points: 10                       # draws of the random parameters, x the grid
seed: 0
chunk: 50                               # trajectories per task
metrics:
  threshold: 1.0e-3                     # converged: max tr(I - R_e) over the window below
  window: 50.0                          # s, the end of each trajectory
  record_period: 0.1                    # s, resolution of the settling time
parameters:
  plant.inertia[0]: {scale: true, uniform: [0.7, 1.3]}   # true J_11 / controller's J_11
  plant.inertia[1]: {scale: true, uniform: [0.7, 1.3]}
  plant.inertia[2]: {scale: true, uniform: [0.7, 1.3]}
  regulator.k_i: {grid: [0.1, 0.2, 0.4, 0.8, 1.6]}
maps:
  - ['plant.inertia[0]', regulator.k_i]
  - ['plant.inertia[0]', 'plant.inertia[1]']
