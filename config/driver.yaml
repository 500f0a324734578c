# Parameters of the two finger_driver nodes. The shared hardware values (pots.*,
# actuators.*, ft.*, can.*) come from config/hardware.yaml and the geometry from
# config/finger.yaml (both `/**`): pass all three, e.g.
#   ros2 run finger_driver actuator_driver --ros-args \
#     --params-file config/finger.yaml --params-file config/hardware.yaml \
#     --params-file config/driver.yaml
# Transport: the simulator's CAN hub (socketcand on 127.0.0.1) by default; for the
# real finger: -p interface:=socketcan -p channel:=can0 -p bus_kwargs:="''" (a -p applies
# over the node sections below).
actuator_driver:
  ros__parameters:
    interface: socketcand        # python-can interface (socketcand, virtual, socketcan, ...)
    channel: can0                # python-can channel
    bitrate: 0                   # [bit/s] passed to the interface; 0 = leave its own (socketcan: set by `ip link`)
    # extra python-can args: JSON or key=value,...; tcp_tune: TCP_NODELAY + TCP_QUICKACK on the
    # socketcand connection (without it Nagle and delayed ACKs hold a command back up to 40 ms)
    bus_kwargs: '{"host": "127.0.0.1", "port": 29536, "tcp_tune": true}'
    autostart: false             # configure + activate at start-up (the demo sets true)
    configure_timeout: 1.0       # [s] wait for the heartbeat and all four actuators on configure
    command_timeout: 0.05        # [s] a command older than this ramps the torque to zero
    ramp_time: 0.05              # [s] duration of that ramp (0 = step to zero)
    velocity_cutoff: 50.0        # [Hz] first-order low-pass on the pot differences (0 = none)
    max_joint_speed: 10.0        # [rad/s] fastest plausible joint speed: beyond is an impossible jump
    jump_tolerance: 0.02         # [rad] pot-noise allowance on top of max_joint_speed * dt
    bad_frame_limit: 3           # consecutive bad-CRC / repeated-counter feedback frames: actuator fault
    missed_cycle_limit: 3        # consecutive cycles without an actuator's feedback: actuator fault
    feedback_timeout: 0.05       # [s] total feedback silence: fault. One pair missing for 3 cycles is caught
                                 # frame by frame; this covers silence, sized above the simulator's stalls
    host_stall_threshold: 0.02   # [s] a longer gap between two turns of the receive thread (normally 1 ms) is
                                 # the host frozen or starved, not the bridge silent: left out of that silence
                                 # (counted as host_stalls; the bridge's own 20 ms watchdog still acts)
    heartbeat_timeout: 0.5       # [s] heartbeat age reported as lost (warning)
    enable_timeout: 0.2          # [s] after enabling, the feedback must show all four drives on this soon;
                                 # once it has, a drive reported off is a fault (the bridge stopped obeying)
    diagnostics_period: 1.0      # [s] /diagnostics period
    closure_tolerance: 0.002     # [m] loop-closure residual of the pots reported as a warning
    idle_period: 0.001           # [s] receive timeout = period of the time-based checks
    torque_slew_limit: 0.5       # [N*m per cycle] largest change of an applied torque from one command
                                 # frame to the next (500 N*m/s at 1 kHz): a command step of 1e6 N*m
                                 # reaches the 1.5 N*m limit in 3 cycles, not 1. The controller's own
                                 # steps stay below it (largest 0.34 N*m in a 14 s lock-step run), so
                                 # the normal loop is not slowed
    reconnect_period: 0.5        # [s] wait before reopening a lost bus (the hub died); doubled per
                                 # failed attempt up to 2 s. The fault stays latched: ~/reset brings it back

ft_sensor:
  ros__parameters:
    interface: socketcand
    channel: can0
    bitrate: 0
    bus_kwargs: '{"host": "127.0.0.1", "port": 29536, "tcp_tune": true}'
    frame_id: ft_sensor          # frame of /ft_sensor/wrench (axes parallel to the base frame)
    cutoff: 0.0                  # [Hz] first-order low-pass cutoff (0 = none; < ft_rate / 2)
    stale_timeout: 0.05          # [s] no sample for this long: stop publishing, report ERROR
    tare_window: 0.1             # [s] window a ~/tare averages (50 samples at 500 Hz)
    tare_max_std_force: 0.05     # [N] largest force standard deviation in that window (steady)
    tare_max_std_torque: 0.005   # [N*m] largest torque standard deviation
    diagnostics_period: 1.0      # [s] /diagnostics period
    reconnect_period: 1.0        # [s] retry period while the bus cannot be opened or was lost
    idle_period: 0.005           # [s] receive timeout = period of the stale check
