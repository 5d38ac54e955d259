# Baseline for paper_so3_vehicle.yaml: the same vehicle (gyro bias and noise, disturbance
# torque) without an estimator: the regulator propagates its attitude from the raw gyro
# and has no disturbance estimate, as the paper's regulator does.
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
    attitude_source: gyro       # propagated from the raw gyro from X(0)
    disturbance_estimate: false
/**/plant:
  ros__parameters:
    model: rigid_body
    inertia: [2.0, 1.5, 1.0]  # kg m^2, true J
    initial_rate: [0.0, 0.0, 0.0]
    integrator_substeps: 1
    gyro_bias: [0.02, 0.02, 0.02]        # rad/s, uncalibrated MEMS gyro
    gyro_bias_random_walk: 1.0e-4        # rad/s/sqrt(s)
    rate_noise_std: 1.0e-3               # rad/s per sample, white gyro noise
    estimator: false                     # imu carries the raw gyro
    disturbance_torque: [0.05, 0.05, 0.05]           # N m, body frame
    noise_seed: 7
simulation:
  ros__parameters:
    duration: 400.0
    mode: sampled
    dt: 0.01
