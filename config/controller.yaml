# The compliance controller node (finger_control, seed 000). Pass it with the shared files:
#   ros2 run finger_control compliance_controller --ros-args \
#     --params-file config/finger.yaml --params-file config/controller.yaml
# SI units: N/m (tip stiffness, base frame: x along the wall, y into it), N*m/rad (joint
# stiffness), N*m*s/rad (joint damping), N*m (torques), m, s. Arrays are in actuator order
# (joints 1, 3, 4, 5). Every value can be changed live with `ros2 param set` except the
# read-only ones (control_mode, control_rate, stiffness_pose); a stiffness is accepted only when it is
# symmetric positive definite and realisable at the current pose and along the task.
# On the command line, -p stiffness.k_yy:=700.0 applies over this file (finger_control.node_config);
# stiffness.matrix: [k_xx, k_xy, k_yy] sets the three as one value.
compliance_controller:
  ros__parameters:
    # --- how the stiffness is produced
    scheme: joint_based          # joint_based (eqs 34-40, four joint springs) | operational (former, eqs 1-3)
                                 # | dynamics (free-space tracking, seed 001 eqs 17, 18, 29, 30: see dynamics.*)
    preload_correction: true     # include T_phi . H of eq 34 with the applied torques (Fig 7; false: Fig 6)
    stiffness:                   # k_xx, k_xy, k_yy [N/m] default to experiment.* (config/finger.yaml)
      ramp_time: 0.5             # [s] K, force target and law changes are blended over this
    weights: [1.0, 1.0, 1.0, 1.0]   # diagonal of W in eq 40 (= experiment.weights)
    # k_min, k_max [N*m/rad]: experiment.k_min, experiment.k_max (config/finger.yaml)
    damping: [0.03, 0.03, 0.03, 0.03]       # [N*m*s/rad] joint damping (stable 0.02-0.05 on the sim)
    torque_limit: [1.4, 1.4, 0.9, 0.9]      # [N*m] below the bridge's clamp (hardware.yaml 1.5, 1.5, 1.0, 1.0)
    deadband_compensation: [0.02, 0.02, 0.02, 0.02]  # [N*m] the USM command dead zone (sim.yaml actuator_model)
    prestress: 0.03              # [N*m] least |total torque| per actuator, on its load's side (seed 001 eq 14), tip-force free
    load_distribution:
      weights: [1.0, 1.0, 1.0, 1.0]  # [1] weighting M of the drives' share of the tip load, joints 1, 3, 4, 5
                                 # (seed 001 section 7.2, eq 12): a heavier drive carries less, the tip
                                 # force is kept; all equal = the springs' own torques (docs/REDUNDANCY.md)
    velocity_cutoff: 150.0       # [Hz] damp with the differentiated fused pose through this low-pass (0: use
                                 # /joint_states velocities). On the plant with motor speed droop the loop model
                                 # (finger_control.stability) is stable from 25 to 1000 Hz at 500 Hz and 1 kHz,
                                 # but a lower cutoff costs stiffness range: the largest stable K along a wide
                                 # diagonal falls 10 % from 1000 to 150 Hz, 16 % at 100 Hz (joint-based). 150 Hz
                                 # cut the torque's cycle-to-cycle jitter by 45-55 % against 1000 Hz in lock step
                                 # (bench/bench_velocity_cutoff.py), and with it the wall force's peaks in real
                                 # time (README, Measured). Without droop every cutoff is unstable.
    stiffness_pose: planned      # planned (the task's equilibrium, on the wall while pressing) | measured:
                                 # where the joint k are synthesised; measured adds G^T diag(e) dk/du under
                                 # load (3.7 % at 3 N on the sim, planned 0.1 %). Read-only.
    check_samples: 7             # poses along the slide at which a new stiffness is checked
    estimation:
      residual_threshold: 0.02   # [rad] a pot farther than this from the closure fit is suspect
    # --- the hybrid task (seed 000 section 5): position along x, force along y
    task:                        # wall_y, x_start, x_end [m] default to experiment.* (config/finger.yaml)
      mode: wall_slide           # wall_slide | hold | free_slide (the slide at y = hold_y, free space)
      speed: 0.01                # [m/s] mean slide speed (duration 0: from the speed)
      duration: 0.0              # [s] slide time; 0 derives it from speed
      approach_time: 2.0         # [s] from the start-up pose to the slide start
      dwell_time: 1.0            # [s] pressing at each end before sliding
      back_and_forth: true       # keep sliding between the ends (the demo)
      hold_x: -0.010             # [m] hold mode target
      hold_y: 0.080              # [m]
    force:                       # target [N] defaults to experiment.force (6 mm penetration at K_yy, eq 41)
      feedback_gain: 0.0         # [m/(N*s)] closed-loop force correction from /ft_sensor/wrench; 0 = open loop
      correction_limit: 0.005    # [m] bound on that correction
    # --- the dynamics scheme (scheme: dynamics; seed 001 section 8): free-space tracking of the task's
    # tip path (task.mode free_slide or hold) by the closed-chain inverse dynamics (eq 12) of the
    # plant model in stability.plant_config (links.*, gravity, friction.viscous, speed_droop; the
    # nominal geometry of finger.yaml). Gains act on theta1, theta3 (stable on the sim's linearised
    # loop up to about 2x these: the stability check rejects unstable ones; docs/REDUNDANCY.md).
    dynamics:
      law: amended_pd            # augmented_pd (eq 17) | computed_torque (eq 18) | amended_pd (eq 29) |
                                 # amended_computed_torque (eq 30): 29/30 feed back only through joints 1, 3
      kp: [16.0, 16.0]           # [N*m/rad] K_P of the PD laws (17, 29)
      kd: [0.02, 0.02]           # [N*m*s/rad] K_D of the PD laws (the drives' speed droop adds 0.05 each)
      bandwidth: 50.0            # [Hz] computed-torque laws (18, 30): K_P = (2 pi f)^2, K_D = 2 z (2 pi f)
      damping_ratio: 0.7         # [1] z of the computed-torque laws
    # --- stability validation (finger_control.stiffness_guard): a stiffness whose sampled closed loop
    # (plant inertia and damping, one cycle of delay at control_rate) is unstable is rejected with the
    # nearest stable K. The plant: links.*, friction.viscous, actuator_model.{rotor_inertia, rotor_viscous,
    # speed_droop, time_constant, gear_stiffness, gear_damping} of sim.yaml and actuators.gear_ratio of
    # hardware.yaml in plant_config. Read-only.
    stability:
      check: true                # false: realisability only
      plant_config: ""           # folder with sim.yaml and hardware.yaml ("": the project's config/)
      without_droop: false       # validate against that plant with speed_droop = 0
      min_decay_rate: 1.0        # [1/s] every closed-loop mode must decay at least this fast
    # --- node
    control_mode: on_message     # on_message | timer: equal median latency (bench/bench_controller.py);
                                 # on_message has no timer-phase wait and no idle wake-ups
    control_rate: 1000.0         # [Hz] timer mode only
    joint_state_timeout: 0.02    # [s] older joint states stop commanding
    wrench_timeout: 0.05         # [s] older wrenches are ignored by the force correction
    driver_diagnostic_name: actuator_driver   # /diagnostics status prefix of the driver (ERROR/STALE: stop)
    ft_diagnostic_name: ft_sensor  # /diagnostics status prefix of the F/T reader (latched fault: no force correction)
    frame_id: finger_base        # frame of ~/tip and ~/tip_force
    state_decimation: 10         # ~/tip, ~/tip_force, ~/stiffness every 10th cycle (100 Hz at 1 kHz)
