# finger-stack: the main job (the whole stack on the simulator). Not a node's params file
# of its own: finger-stack reads it (section finger_stack) and passes the values on.
finger_stack:
  ros__parameters:
    duration: 14.0               # [s] experiment time once every node is up; in lock step simulated
                                 # time from the first enabled command (the wall clock bounds it at
                                 # max(60 s, 4 x duration), and a run cut by that bound fails)
    layout: one_process          # one_process (driver + F/T reader + controller in one process) | separate
    lockstep: true               # the simulated finger waits for each cycle's answer (deterministic; RTF <= 1).
                                 # Real time (--real-time) at 1 kHz depends on the host: on an AMD EPYC VM
                                 # 10-minute runs held every target, quiet and with a busy core; on a Xeon VM a
                                 # stall of either process by the host (100-330 ms with a busy core) ended them
                                 # (README, Measured). Lock step holds whatever the load.
    realtime_priority: 50        # SCHED_FIFO priority of the inner loop and the simulator (0 = off);
                                 # refused without privileges, then logged and run at normal priority
    pin_cpus: false              # true: the simulator on the first CPU, the inner-loop process on the second
                                 # (the real-time figures of the README were measured so). Off by default: a
                                 # control stack pinned to one CPU hung at start-up twice on a loaded machine
                                 # (its threads run SCHED_FIFO at two levels; the lower one never got the CPU
                                 # back, and even SIGABRT went unhandled); lock step needs no pinning.
    lockstep_timeout: 0.5        # [s] --lockstep: wall time the bridge waits for the answer to a cycle
    lockstep_host_timeout: 3.0   # [s] --lockstep: the driver's feedback_timeout and command_timeout and
                                 # the F/T reader's stale_timeout. In lock step the simulator is the clock: it pauses for
                                 # every late answer, so a host-time silence shorter than its own wait would
                                 # fault the host on the simulator's pauses. Keep it above lockstep_timeout.
                                 # It was 1 s until a quiet-machine run of the main job latched NO_FEEDBACK
                                 # (no feedback for 1.0 s: the simulator's loop thread sat in a 1 ms receive
                                 # wait for over 0.7 s, its stack dump showed; cause not found). 3 s alone
                                 # did not cure that (one run stuck 3 s): the simulator's wait watchdog ends
                                 # such a wait now (README, Lock step).
    progress_period: 1.0         # [s] progress line (phase, time, force) while it runs
    check:                       # the run passes when (judged from its bag, simulator ground truth):
      force_band: 1.5            # [N] |Fy - experiment.force| stays within this while pressing
      press_threshold: 2.5       # [N] Fy that counts as pressing (the finger must reach it)
      release_threshold: 1.0     # [N] Fy below which the contact counts as released
      settle_time: 0.5           # [s] the window starts this long after the first press, ends as long before the release
      min_window: 1.0            # [s] shortest pressing window that counts
