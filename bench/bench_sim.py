"""Real-time factor and CPU use of the simulator (plant + bridge + CAN hub) at 500 Hz
and 1 kHz frame rates, and the CAN hub's round-trip latency.

Run: .venv/bin/python bench/bench_sim.py [--seconds 5] [--rates 500 1000]

1. *Sim in real time, with a host.* For each bridge cycle rate the
   :class:`~finger_sim.sim_runner.SimBridgeRunner` runs in real time on the CAN
   hub (its own thread, as in ``ros2 run finger_sim sim``) while a host process
   (python-can's stock ``socketcand`` client, a separate process) sends a torque
   command every cycle with the drives disabled (the plant holds still; the cost
   of a moving plant is bench/bench_plant.py's) and reads every frame. Printed:
   real-time factor (simulated / wall time), overruns (cycles started more
   than one period late), mean cost of one cycle, frames per second, and CPU
   use of the simulator process (process CPU time / wall time; 100 % = one
   core) and of the host process.
2. *Hub round trip.* A socketcand client sends a frame, an in-process client of
   the hub answers it, the socketcand client receives the answer: median and
   99th percentile of the round trip over ``--pings`` pings; the same through
   python-can's virtual bus (two threads) for comparison.

The machine, its load average and the command line are printed with the figures.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
for _pkg in ("finger_control", "finger_driver", "finger_sim"):
    sys.path.insert(0, str(REPO / "src" / _pkg))

import can  # noqa: E402

from finger_driver.can_bus import open_bus  # noqa: E402
from finger_sim.can_hub import CanHub  # noqa: E402
from finger_sim.sim_runner import SimBridgeRunner  # noqa: E402
from machine import describe_machine  # noqa: E402

HOST_SCRIPT = """
import sys, time
sys.path[:0] = {paths!r}
from finger_driver.can_bus import open_bus
from finger_driver.protocol import TorqueCommand, encode
import can
port, rate, seconds = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
bus = open_bus("socketcand", "can0", kwargs={{"port": port}})
period, received, counter = 1.0 / rate, 0, 0
start = time.monotonic()
deadline = start
while time.monotonic() - start < seconds:
    now = time.monotonic()
    if now >= deadline:
        can_id, data = encode(TorqueCommand((0.0,) * 4, (False,) * 4, counter))
        bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        counter = (counter + 1) % 16
        deadline += period
    message = bus.recv(timeout=max(0.0, deadline - time.monotonic()))
    while message is not None:
        received += 1
        message = bus.recv(timeout=0.0)
bus.shutdown()
print(received)
"""




def bench_realtime(rate: float, seconds: float) -> None:
    """One real-time run at ``rate`` [Hz] with a host process on the hub."""
    overrides = {"can.cycle_rate": rate, "can.ft_rate": min(500.0, rate)}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with CanHub(port=0) as hub:
        runner = SimBridgeRunner.from_config_dir(
            REPO / "config", hub.local_bus("can0"), overrides, own_bus=True
        )
        paths = [str(REPO / "src" / p) for p in ("finger_control", "finger_driver", "finger_sim")]
        host = subprocess.Popen(
            [sys.executable, "-c", HOST_SCRIPT.format(paths=paths), str(hub.port), str(rate), str(seconds)],
            stdout=subprocess.PIPE,
            text=True,
        )
        if not hub.wait_for_clients(1, 15.0):
            host.kill()
            raise RuntimeError("the host process did not connect")
        cpu0, wall0 = time.process_time(), time.monotonic()
        runner.start()
        output, _ = host.communicate(timeout=seconds + 30.0)
        wall = time.monotonic() - wall0
        cpu = time.process_time() - cpu0
        runner.stop()
        stats = runner.stats()
        runner.shutdown()
    child = resource.getrusage(resource.RUSAGE_CHILDREN)
    host_cpu = child.ru_utime + child.ru_stime - before.ru_utime - before.ru_stime
    received = int(output.strip() or 0)
    print(
        f"  {rate:6.0f} Hz | RTF {stats.real_time_factor:5.3f} | overruns {stats.overruns:5d} "
        f"of {stats.cycles} cycles, slips {stats.slips} | cycle cost {stats.mean_cycle_cost * 1e3:5.3f} ms "
        f"| max lateness {stats.max_lateness * 1e3:6.2f} ms | frames tx {stats.tx_frames / wall:6.0f}/s "
        f"rx {stats.rx_frames / wall:5.0f}/s, host heard {received / wall:6.0f}/s "
        f"| CPU sim {100 * cpu / wall:5.1f} % host {100 * host_cpu / wall:5.1f} % "
    )


def _ping(name: str, server: can.BusABC, probe: can.BusABC, pings: int) -> None:
    """``probe`` sends, a thread echoes on ``server``, ``probe`` receives: round-trip figures."""
    stop = threading.Event()

    def echo() -> None:
        while not stop.is_set():
            message = server.recv(timeout=0.05)
            if message is not None:
                server.send(can.Message(arbitration_id=0x180, data=message.data, is_extended_id=False))

    thread = threading.Thread(target=echo, daemon=True)
    thread.start()
    times = []
    try:
        for k in range(pings):
            start = time.perf_counter()
            probe.send(can.Message(arbitration_id=0x100, data=k.to_bytes(4, "little"), is_extended_id=False))
            if probe.recv(timeout=2.0) is None:
                raise RuntimeError(f"{name}: ping {k} lost")
            times.append(time.perf_counter() - start)
    finally:
        stop.set()
        thread.join()
    times.sort()
    print(
        f"  {name:32s} | round trip median {statistics.median(times) * 1e3:6.3f} ms, "
        f"p99 {times[int(0.99 * len(times)) - 1] * 1e3:6.3f} ms, max {times[-1] * 1e3:6.3f} ms "
        f"({pings} pings)"
    )


def bench_latency(pings: int) -> None:
    """Round trip TCP client -> hub -> in-process client -> hub -> TCP client; and the
    same through python-can's virtual bus."""
    with CanHub(port=0) as hub:
        local = hub.local_bus("can0")
        client = open_bus("socketcand", "can0", kwargs={"port": hub.port, "tcp_tune": True})
        try:
            hub.wait_for_clients(1, 10.0)
            _ping("socketcand hub (TCP, loopback)", local, client, pings)
        finally:
            client.shutdown()
            local.shutdown()
    with (
        can.Bus(interface="virtual", channel="bench-latency") as server,
        can.Bus(interface="virtual", channel="bench-latency") as probe,
    ):
        _ping("python-can virtual (threads)", server, probe, pings)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="[s] wall time per real-time run")
    parser.add_argument(
        "--rates", type=float, nargs="+", default=[500.0, 1000.0], help="[Hz] bridge cycle rates"
    )
    parser.add_argument("--pings", type=int, default=2000, help="round trips for the latency figure")
    args = parser.parse_args()
    sys.setswitchinterval(0.0005)  # as finger_sim.sim_node.main does
    print("bench_sim: " + describe_machine("python-can " + can.__version__))
    print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f}; command: {' '.join(sys.argv)}")
    print("real-time sim on the CAN hub with a socketcand host process (drives off):")
    for rate in args.rates:
        bench_realtime(rate, args.seconds)
    print("CAN hub round-trip latency:")
    bench_latency(args.pings)
    return 0


if __name__ == "__main__":
    sys.exit(main())
