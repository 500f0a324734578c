"""rosbag2 bags of the finger: record, replay, reindex, inspect and plot.

Pure modules (no rclpy): :mod:`.writer` (bag folders, splits, ``metadata.yaml``),
:mod:`.mcap_file` (MCAP files through the official ``mcap`` Writer),
:mod:`.mcap_recovery` (scan and lossless repair of torn MCAP files), :mod:`.sqlite_file`
(rosbag2 ``.db3`` files), :mod:`.msgtypes` (type definitions, hashes and QoS as bags
store them), :mod:`.recorder` (the recorder's queue and writer thread), :mod:`.replay`
(the replay and ``/clock`` schedules), :mod:`.reindex` (``finger-bag reindex``),
:mod:`.series` and :mod:`.plot` (reading and plotting), :mod:`.controller_replay`,
:mod:`.synth` (synthetic bags for tests and benchmarks) and :mod:`.cli` (``finger-bag``).

ROS nodes (thin): :mod:`.recorder_node` (``finger-record``), :mod:`.replay_node`
(``finger-replay``); :mod:`.ros` converts QoS and message classes, :mod:`.procs`
starts the recorder as a process.
"""
