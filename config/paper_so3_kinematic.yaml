# Proposition 2 of the paper: the body rate Omega is the input (kinematic plant R' = R Omega_x),
# with the Section 5 exosystem and gains.
/**:
  ros__parameters:
    group: SO3
    reference_directions: [1.0, 0.0, 0.0,  0.0, 1.0, 0.0]
    harmonic_frequencies: [1.0, 5.0, 7.0]
    include_constant: false
    control_period: 0.01
    vehicle_initial_attitude_ypr_deg: [0.0, 0.0, 0.0]
/**/exosystem:
  ros__parameters:
    harmonic_amplitudes: [1.0, 0.0, 0.0,  0.0, 2.0, 0.0,  0.0, 0.0, 3.0]
    initial_attitude_ypr_deg: [180.0, 45.0, 45.0]
/**/regulator:
  ros__parameters:
    mode: kinematic
    internal_model: full
    k_p: 2.0
    k_i: 0.4
    direction_weights: [1.0, 1.0]
/**/plant:
  ros__parameters:
    model: kinematic
simulation:
  ros__parameters:
    duration: 400.0
    mode: continuous
    dt: 0.01
