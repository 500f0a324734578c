# The finger's hardware description, shared by the simulator (which emulates
# it) and the drivers (which calibrate it away). See docs/can_protocol.md.
/**:
  ros__parameters:
    can:
      bitrate: 1000000            # [bit/s] classic CAN
      cycle_rate: 1000.0          # [Hz] bridge feedback / command cycle
      ft_rate: 500.0              # [Hz] F/T frame pair rate (bus load, docs/can_protocol.md)
      heartbeat_rate: 10.0        # [Hz]
      watchdog_timeout: 0.02      # [s] bridge turns the motors off when commands stop this long
    actuators:
      # Order is always actuator order: joints 1, 3, 4, 5.
      joints: [1, 3, 4, 5]
      gear_ratio: [15.0, 15.0, 15.0, 15.0]        # motor turns per joint turn
      torque_limit: [1.5, 1.5, 1.0, 1.0]          # [N*m] at the joint, bridge saturation
    pots:
      # Joint angle theta [rad] -> 12-bit ADC counts: counts = offset + gain * theta.
      offset: [2048.0, 2048.0, 2048.0, 2048.0]    # [counts] at theta = 0
      gain: [651.9, 651.9, 651.9, 651.9]          # [counts/rad] (4096 counts over 360 deg)
      min_counts: [40, 40, 40, 40]                # calibrated range: below is a fault
      max_counts: [4055, 4055, 4055, 4055]        # calibrated range: above is a fault
    ft:
      # Raw int16 gauge counts s -> wrench w = calibration (6x6, row-major) @ (s / counts_per_unit)
      # with counts_per_unit = [cpf, cpf, cpf, cpt, cpt, cpt]. Wrench in the sensor frame
      # (axes parallel to the base frame: x along the wall, y into the wall, z out of the
      # finger plane). It measures the wrench the fingertip applies to the wall: pressing
      # gives Fy > 0.
      calibration: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                    0.0, 1.0, 0.0, 0.0, 0.0, 0.0,
                    0.0, 0.0, 1.0, 0.0, 0.0, 0.0,
                    0.0, 0.0, 0.0, 1.0, 0.0, 0.0,
                    0.0, 0.0, 0.0, 0.0, 1.0, 0.0,
                    0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
      counts_per_force: 1000.0     # [counts/N]
      counts_per_torque: 10000.0   # [counts/(N*m)]
      rated_force: 30.0            # [N] per axis, beyond this the sensor saturates
      rated_torque: 1.5            # [N*m] per axis
