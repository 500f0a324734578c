# Bag record and replay (finger_sim.bags.recorder_node, finger_sim.bags.replay_node).
# Node names are the executables': `record` (ros2 run finger_sim record / finger-record)
# and `replay` (ros2 run finger_sim replay / finger-replay).
#   ros2 run finger_sim record --ros-args --params-file config/recorder.yaml -p output:=runs/wall_01
#   ros2 run finger_sim replay --ros-args --params-file config/recorder.yaml -p bag:=runs/wall_01
record:
  ros__parameters:
    output: ""                    # bag folder (created, must not exist); "" = finger_YYYY_MM_DD-HH_MM_SS
    storage: mcap                 # mcap | sqlite3
    topics:                       # recorded topics (ignored when all: true)
      - /joint_states
      - /finger/effort_command
      - /ft_sensor/wrench
      - /compliance_controller/tip
      - /compliance_controller/tip_force
      - /compliance_controller/stiffness
      - /compliance_controller/cycle_input   # per-update inputs and torques: finger-bag controller-replay
      - /compliance_controller/settings      # its settings and their changes (latched YAML)
      - /sim/joint_states
      - /sim/tip
      - /sim/contact_wrench
      - /diagnostics
      - /parameter_events
      - /rosout
    all: false                    # record every discovered topic
    exclude: [""]                 # never recorded ("" = none)
    discovery_period: 0.05        # [s] how often new topics are looked for (a topic is recorded within 50 ms of appearing)
    max_bagfile_size: 0           # [bytes] split the bag into a new file at this size; 0 = never (min 86016 sqlite3, 65536 mcap)
    max_bagfile_duration: 0.0     # [s] split at this span of receive time; 0 = never
    chunk_size: 262144            # [bytes] pending messages written out (MCAP chunk / sqlite3 commit) at this size
    flush_interval: 0.5           # [s] ... and at least this often: a SIGKILL loses at most this much
    fsync: false                  # fsync every write-out (survives power loss; more I/O)
    compression: none             # MCAP chunk compression: none | zstd | lz4 (sqlite3: none)
    queue_size: 100000            # [messages] writer queue bound; beyond it messages are dropped and counted
    subscription_depth: 5000      # [messages] keep-last depth of the recorder's subscriptions (holds the lock-step
                                  # simulator's latched 4000-sample ground truth for a late subscription)
    turn_pause: 0.003             # [s] pause after each executor turn: what arrives meanwhile waits in the
                                  # subscriptions' queues and is taken in one burst (half the recorder's CPU at 1 kHz)
    diagnostics_period: 1.0       # [s] per-topic counts on /diagnostics
    start_paused: false           # start paused (resume with the ~/resume service)

replay:
  ros__parameters:
    bag: ""                       # bag folder to replay (required)
    rate: 1.0                     # playback speed factor (2.0 = twice as fast)
    loop: false                   # start again after the last message
    topics: [""]                  # replayed topics ("" = all)
    exclude: [""]                 # not replayed
    remap: [""]                   # "/from:=/to" renames, e.g. ["/sim/joint_states:=/joint_states"]
    start_offset: 0.0             # [s] skip the bag's first seconds
    clock: 0.0                    # [Hz] publish /clock (rosgraph_msgs/Clock) with the playback time; 0 = off
    delay: 1.0                    # [s] wait before the first message (lets subscribers match)
    start_paused: false           # start paused (resume with the ~/resume service)
    tick_period: 0.001            # [s] publishing timer period (timing resolution)
    exit_at_end: true             # exit after the last message
    min_depth: 10                 # [messages] smallest keep-last depth of the publishers
