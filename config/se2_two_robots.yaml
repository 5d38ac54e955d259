# The paper's mobile-robot example on SE(2) (Section 2.2, Figure 1): the controlled robot
# tracks an exosystem robot from relative position measurements of two points fixed to it,
# with the general regulator of Theorem 1.  Points are homogeneous (x, y, 1); velocities
# are (vx, vy, w) in the inertial frame (right-invariant exosystem).
/**:
  ros__parameters:
    group: SE2
    reference_directions: [1.0, 0.0, 1.0,  0.0, 1.0, 1.0]
    harmonic_frequencies: [0.5]
    include_constant: true
    control_period: 0.01
    vehicle_initial_pose: [1.0, 0.0, 0.0,  0.0, 1.0, 0.0,  0.0, 0.0, 1.0]   # at the origin
/**/exosystem:
  ros__parameters:
    harmonic_amplitudes: [0.2, 0.0, 0.3]          # vx, vy (m/s), w (rad/s) at 0.5 rad/s
    harmonic_phases: [0.0, 0.0, 1.5707963267948966]
    constant_velocity: [0.5, 0.0, 0.1]
    initial_pose: [0.0, -1.0, 2.0,  1.0, 0.0, 1.0,  0.0, 0.0, 1.0]   # 90 deg, at (2, 1)
/**/regulator:
  ros__parameters:
    mode: general
    internal_model: full
    k_p: 2.0
    k_i: 0.4
    direction_weights: [1.0, 1.0]
/**/plant:
  ros__parameters:
    model: kinematic
simulation:
  ros__parameters:
    duration: 120.0
    mode: continuous
    dt: 0.01
