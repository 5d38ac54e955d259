# Section 5 of the paper, uncertain inertia: controller J = diag(2, 1.5, 1), true J = diag(2.2, 1.3, 1.1).
# backstepping torque of Proposition 3.  ros2 params-file form: the same file configures
# the simulator (`lie-regulator simulate`) and the nodes (`--ros-args --params-file`).
/**:
  ros__parameters:
    group: SO3
    reference_directions: [1.0, 0.0, 0.0,  0.0, 1.0, 0.0]   # y°_1 = e1, y°_2 = e2
    harmonic_frequencies: [1.0, 5.0, 7.0]                   # rad/s, Omega_d = (cos t, 2 cos 5t, 3 cos 7t)
    include_constant: false
    control_period: 0.01                                   # s
    vehicle_initial_attitude_ypr_deg: [0.0, 0.0, 0.0]     # R(0) = I
/**/exosystem:
  ros__parameters:
    harmonic_amplitudes: [1.0, 0.0, 0.0,  0.0, 2.0, 0.0,  0.0, 0.0, 3.0]   # rad/s per frequency
    harmonic_phases: []
    initial_attitude_ypr_deg: [180.0, 45.0, 45.0]
/**/regulator:
  ros__parameters:
    mode: backstepping
    law: corrected            # 'printed' reproduces the paper's eqs. (SO3-BS-Gamma/Beta) as printed
    internal_model: full
    k_p: 2.0
    k_i: 0.4
    k_d: 2.0
    inertia: [2.0, 1.5, 1.0]  # kg m^2, controller's J
    direction_weights: [1.0, 1.0]
/**/plant:
  ros__parameters:
    model: rigid_body
    inertia: [2.2, 1.3, 1.1]  # kg m^2, true J (unknown to the controller)
    initial_rate: [0.0, 0.0, 0.0]
    integrator_substeps: 1
simulation:
  ros__parameters:
    duration: 400.0
    mode: continuous
    dt: 0.01
