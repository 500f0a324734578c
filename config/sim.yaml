# The simulated finger (finger_sim plant): masses, friction, actuator and
# sensor models, the wall. Read together with config/finger.yaml (geometry)
# and config/hardware.yaml (gear ratios, pot and F/T calibration).
# SI units; angles in rad; torques at the joint side of the gears.
sim:
  ros__parameters:
    seed: 1                      # seed of the plant's noise generator (tests are reproducible)
    integrator_rate: 2000.0      # [Hz] fixed internal RK4 step (>= 2 kHz); step(dt) is cut into
                                 # ceil(dt * rate) equal substeps. The stiffest mode (gear meshes
                                 # with the rotors against the links, tip on the wall) is
                                 # ~3.0e3 rad/s: |omega h| ~ 1.5, inside RK4's bound of 2.8; the
                                 # smoothed friction's rate is ~0.4 / h (bound 2.8).
    max_condition: 1000.0        # cond(d(x,y)/d(theta1,theta3)) beyond which the plant stops with
                                 # PlantSingularityError (the controller's bound is tighter)
    gravity: [0.0, 0.0, -9.81]   # [m/s^2] base frame. Default: finger plane horizontal (z is carried
                                 # by the bearings and does not enter the planar dynamics), so the
                                 # open-loop wall force is not biased by the link weights.
                                 # Finger plane vertical, pressing down onto a horizontal surface:
                                 # [0.0, 9.81, 0.0] (gravity along +y, into the wall).
    geometry_error:
      # A misplaced right base joint (joint 3, the drive unit of the right chain), as seed 001
      # section 8.4 displaces a drive unit: the plant's kinematics and dynamics use
      # geometry.base3 + base_offset, the controller keeps the nominal config/finger.yaml.
      # 5 % of l1 along x: [0.00325, 0.0] (bench/bench_dynamics.py, docs/REDUNDANCY.md).
      base_offset: [0.0, 0.0]    # [m] base frame (dx, dy), |offset| <= 10 mm
    initial:
      tip: [-0.010, 0.085]       # [m] base frame, start pose (inverse kinematics), at rest:
                                 # mid-slide of the wall experiment, 5 mm short of the wall
    links:
      # Links 1, 2 (joint 2 to the tip, incl. its outer part l5), 3, 4. The floating
      # actuators' stators are lumped in: motor 4 on link 3, motor 5 on link 4.
      # Lengths in config/finger.yaml (l1 65, l2 60, l3 25, l4 80 mm).
      mass: [0.020, 0.018, 0.028, 0.030]          # [kg]
      com_x: [0.030, 0.025, 0.017, 0.045]         # [m] along the link from its proximal joint
      com_y: [0.0, 0.002, 0.0, -0.001]            # [m] across the link (to its left)
      inertia: [6.6e-6, 4.7e-6, 2.0e-6, 1.5e-5]   # [kg*m^2] about the centre of mass, about z
    friction:
      # Joints 1..5. Small enough that a 500 N/m tip stiffness is measurable: 2 mN*m of
      # Coulomb friction is ~0.04 N at the tip, 1 % of the 3 N of the wall experiment.
      viscous: [2.0e-4, 1.0e-4, 2.0e-4, 1.0e-4, 1.0e-4]   # [N*m*s/rad]
      coulomb: [2.0e-3, 1.0e-3, 2.0e-3, 1.0e-3, 1.0e-3]   # [N*m]
      coulomb_speed: 0.2         # [rad/s] tanh smoothing of the Coulomb term (no joint stiction).
                                 # Its low-speed slope coulomb/speed is a stiff damping for the
                                 # explicit RK4: at 2 kHz 0.05 rad/s (with efficiency_speed 0.05)
                                 # went unstable in contact (a spurious mode, rates no longer
                                 # matching the angles); 0.1 was stable, 0.2 keeps a 2x margin.
    joint_limits:
      # Mechanical end stops of the passive-side joints 2, 4, 5: `margin` inside the
      # working mode of config/finger.yaml (theta2 in left_elbow * [m, pi - m], theta4 in
      # right_elbow * [m, pi - m], theta5 in coupler * [m, pi - m]), where an unstabilised
      # finger would otherwise run into a singularity (sin theta = 0). Joints 1, 3: none.
      margin: 0.2                # [rad]
      stiffness: 50.0            # [N*m/rad] (1.5 N*m: 0.03 rad into the stop)
      damping: 0.03              # [N*m*s/rad]
      impact_substeps: 10        # RK4 steps per integrator step while a stop is engaged or within two
                                 # steps (~2.2e3 rad/s stop contact): an undamped impact keeps 99.9 % of
                                 # its energy over 1 s, against 77-85 % unrefined (test_plant_impacts.py)
    actuator_model:
      # Ultrasonic motors (actuator order: joints 1, 3, 4, 5), joint side of the ~15:1
      # gears (ratios in config/hardware.yaml).
      time_constant: [0.003, 0.003, 0.003, 0.003]  # [s] first-order lag of the drive torque
      max_torque: [1.8, 1.8, 1.2, 1.2]             # [N*m] motor saturation (the bridge clamps
                                                   # earlier, hardware.yaml actuators.torque_limit)
      dead_band: [0.02, 0.02, 0.02, 0.02]          # [N*m] command dead zone
      hold_torque: [1.5, 1.5, 1.5, 1.5]            # [N*m] holding torque of a disabled USM (brake)
      slip_ratio: [0.8, 0.8, 0.8, 0.8]             # sliding / holding friction when it gives way
      rotor_inertia: [1.0e-7, 1.0e-7, 1.0e-7, 1.0e-7]  # [kg*m^2] motor side (x ratio^2 at the joint)
      rotor_viscous: [1.0e-4, 1.0e-4, 1.0e-4, 1.0e-4]  # [N*m*s/rad] driven rotor
      speed_droop: [0.05, 0.05, 0.05, 0.05]        # [N*m*s/rad] joint side: the driven USM's torque
                                                   # falls with speed (a friction drive; stall torque
                                                   # / no-load speed ~ 0.01 N*m / 45 rad/s motor side,
                                                   # x 15^2). This damping is what lets a control loop
                                                   # 10 ms late hold a 5000 N/m tip (without it, one
                                                   # cycle of delay at 1 kHz is unstable).
      backlash: [0.002, 0.002, 0.002, 0.002]       # [rad] total gap at the joint: ~0.1 mm at the
                                                   # tip, against the 6 mm of a 500 N/m, 3 N test
      gear_stiffness: [60.0, 60.0, 60.0, 60.0]     # [N*m/rad] mesh: ~4e4 N/m at the tip, 80x the
                                                   # 500 N/m of the stiffness experiment
      gear_damping: [0.01, 0.01, 0.01, 0.01]       # [N*m*s/rad] mesh
      efficiency: [0.9, 0.9, 0.9, 0.9]             # gear efficiency (load-dependent Coulomb loss)
      efficiency_speed: 0.2                        # [rad/s] smoothing of the efficiency loss (see
                                                   # friction.coulomb_speed for the bound)
      ambient: 25.0                                # [degC]
      thermal_resistance: 8.0                      # [K/W] motor to ambient
      thermal_time_constant: 300.0                 # [s]
      loss_per_torque: 2.0                         # [W/(N*m)] heat per drive torque
      standby_power: 0.5                           # [W] heat while enabled
    pot_model:
      noise: 0.8                 # [counts] std of the ADC noise
    ft_model:
      noise_force: 0.02          # [N] std per force axis
      noise_torque: 0.0005       # [N*m] std per torque axis
      bias: [0.05, -0.08, 0.02, 0.001, -0.001, 0.0005]  # [N, N*m] zero offset (the driver tares it)
      origin_offset: [-0.010, 0.010, 0.0]  # [m] sensor origin: x and z in the base frame, y behind
                                           # the wall surface (origin y = experiment.wall_y + 0.010)
    wall:
      # The wall surface is experiment.wall_y of config/finger.yaml (the wall occupies
      # y >= wall_y, the finger presses in +y).
      stiffness: 20000.0         # [N/m] contact stiffness (3 N: 0.15 mm penetration)
      damping: 20.0              # [N*s/m] contact damping
