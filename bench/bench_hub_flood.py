"""How long a flood from one TCP client holds the bridge's frames back on the CAN hub.

Run: nice -n 19 .venv/bin/python bench/bench_hub_flood.py [--scenarios baseline empty-300k ...]

The simulator's bridge (:class:`~finger_sim.sim_runner.SimBridgeRunner` in real time at
the ``config/`` rates, 1 kHz feedback) runs on the CAN hub in this process, as in
``ros2 run finger_sim sim``. A receiver process (python-can's stock ``socketcand``
client, as the driver uses it) reads every frame and times the arrivals of the
bridge's 0x180 feedback frames. A flooder process (raw TCP) sends one of:

* ``empty-N``: N ``< >`` messages (garbage);
* ``badsend-N``: N ``< send -1 0 >`` lines (malformed sends);
* ``valid-N``: N valid ``< send 555 8 ... >`` frames as fast as it can;
* ``valid20k-S``: valid frames paced at 20 000/s for S seconds;
* ``baseline`` or ``baseline-S``: no flood, for 3 (S) seconds.

A flooder that is disconnected (garbage) connects again and goes on until it has
written N messages; after the last one it waits until the hub has read everything and
closes the connection (written = accepted by the flooder's kernel; a disconnect throws
away what the hub had not read yet). ``--keep-garbage`` disables the garbage disconnect (so the rate
limit and the per-client turns alone are measured); the flooder then reads the hub's
error replies.

Printed per scenario: the largest gap between two 0x180 arrivals at the receiver
(nominal 1 ms), the 99.9th percentile gap, the number of gaps over 10 ms, the largest hub-to-receiver latency
(receiver's clock minus the hub's reception stamp), frames the receiver heard, the
simulator's real-time factor, largest cycle lateness and CPU use (process time of the
simulator + hub process / wall time; 100 % = one core), the flooder's messages
written / connections / seconds, and the hub's counters. No figure is asserted.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
for _pkg in ("finger_control", "finger_driver", "finger_sim"):
    sys.path.insert(0, str(REPO / "src" / _pkg))

from finger_sim.can_hub import CanHub  # noqa: E402
from finger_sim.sim_runner import SimBridgeRunner  # noqa: E402
from machine import describe_machine  # noqa: E402

PATHS = [str(REPO / "src" / p) for p in ("finger_control", "finger_driver", "finger_sim")]

RECEIVER_SCRIPT = """
import sys, threading, time
sys.path[:0] = {paths!r}
from finger_driver.can_bus import open_bus
port = int(sys.argv[1])
bus = open_bus("socketcand", "can0", kwargs={{"port": port}})
stop = threading.Event()
threading.Thread(target=lambda: (sys.stdin.readline(), stop.set()), daemon=True).start()
print("ready", flush=True)
arrivals, latency, heard = [], 0.0, 0
while not stop.is_set():
    message = bus.recv(timeout=0.05)
    while message is not None:
        heard += 1
        if message.arbitration_id == 0x180:
            arrivals.append(time.monotonic())
            latency = max(latency, time.time() - message.timestamp)
        message = bus.recv(timeout=0.0)
bus.shutdown()
gaps = sorted(b - a for a, b in zip(arrivals, arrivals[1:]))
p999 = gaps[int(0.999 * (len(gaps) - 1))] if gaps else float("nan")
late = sum(1 for gap in gaps if gap > 0.010)
largest = gaps[-1] if gaps else float("nan")
print(f"{{largest}} {{p999}} {{latency}} {{heard}} {{len(arrivals)}} {{late}}", flush=True)
"""

FLOODER_SCRIPT = """
import socket, sys, threading, time
port, message, count, rate = int(sys.argv[1]), sys.argv[2].encode(), int(sys.argv[3]), float(sys.argv[4])
written, sent_bytes, connections, start = 0, 0, 0, time.monotonic()

def drain(sock):
    try:
        while sock.recv(1 << 16):
            pass
    except OSError:
        pass

def session():
    sock = socket.create_connection(("127.0.0.1", port), timeout=None)
    sock.recv(64)
    sock.sendall(b"< open can0 >"); sock.recv(64)
    sock.sendall(b"< rawmode >"); sock.recv(64)
    reader = threading.Thread(target=drain, args=(sock,), daemon=True)
    reader.start()
    return sock, reader

while written < count:
    try:
        sock, reader = session()
    except OSError:
        time.sleep(0.001)
        continue
    connections += 1
    try:
        while written < count:
            n = min(512, count - written)
            if rate > 0:  # paced: n messages per n / rate seconds
                due = start + (written + n) / rate
                pause = due - time.monotonic()
                if pause > 0:
                    time.sleep(pause)
            view = memoryview(message * n)
            while view:
                sent = sock.send(view)
                sent_bytes += sent
                view = view[sent:]
            written = sent_bytes // len(message)
        sock.shutdown(socket.SHUT_WR)  # all written: wait until the hub has read it and closes
        reader.join()
    except OSError:
        pass
    finally:
        sock.close()
    written = sent_bytes // len(message)
    sent_bytes = written * len(message)  # a message cut by the disconnect does not count
print(f"{written} {connections} {time.monotonic() - start}", flush=True)
"""

VALID = "< send 555 8 0 1 2 3 4 5 6 7 >"
MESSAGES = {"empty": "< >", "badsend": "< send -1 0 >", "valid": VALID, "valid20k": VALID}


def _scenario(name: str) -> tuple[str, int, float, float]:
    """(message, count, rate [1/s], seconds cap) of a scenario name."""
    kind, _, size = name.partition("-")
    if kind == "baseline":
        return "", 0, 0.0, float(size or 3.0)
    number = float(size.lower().replace("k", "e3").replace("m", "e6"))
    if kind == "valid20k":
        return VALID, int(20_000 * number), 20_000.0, number
    return MESSAGES[kind], int(number), 0.0, 0.0


def run(name: str, keep_garbage: bool, client_rate: float, limit: float) -> None:
    message, count, rate, seconds = _scenario(name)
    with CanHub(port=0, max_malformed_run=10**9 if keep_garbage else 64, max_client_rate=client_rate) as hub:
        runner = SimBridgeRunner.from_config_dir(REPO / "config", hub.local_bus("can0"), own_bus=True)
        receiver = subprocess.Popen(
            [sys.executable, "-c", RECEIVER_SCRIPT.format(paths=PATHS), str(hub.port)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert receiver.stdout is not None
        receiver.stdout.readline()
        hub.wait_for_clients(1, 15.0)
        cpu0, wall0 = time.process_time(), time.monotonic()
        runner.start()
        time.sleep(0.5)  # baseline before the flood
        flood_out = ""
        if count:
            flooder = subprocess.Popen(
                [sys.executable, "-c", FLOODER_SCRIPT, str(hub.port), message, str(count), str(rate)],
                stdout=subprocess.PIPE,
                text=True,
            )
            try:
                flood_out, _ = flooder.communicate(timeout=limit)
            except subprocess.TimeoutExpired:
                flooder.kill()
                flood_out = "killed at the time limit"
            deadline = time.monotonic() + limit  # until the hub has read what reached it
            while hub.stats().clients > 1 and time.monotonic() < deadline:
                time.sleep(0.05)
        else:
            time.sleep(seconds)
        time.sleep(0.5)  # tail after the flood
        hub_stats = hub.stats()
        cpu = 100.0 * (time.process_time() - cpu0) / (time.monotonic() - wall0)
        runner.stop()
        sim = runner.stats()
        out, _ = receiver.communicate("stop\n", timeout=60.0)
        runner.shutdown()
    fields = out.split()
    gap, p999, latency, heard, feedback, late = (
        (float(fields[0]), float(fields[1]), float(fields[2]), int(fields[3]), int(fields[4]), int(fields[5]))
        if len(fields) == 6
        else (float("nan"),) * 3 + (0, 0, 0)
    )
    print(
        f"  {name:14s} | 0x180 max gap {gap * 1e3:7.2f} ms, p99.9 {p999 * 1e3:6.2f} ms, "
        f"{late} gaps > 10 ms, max latency {latency * 1e3:7.2f} ms ({feedback} frames, {heard} heard) "
        f"| sim RTF {sim.real_time_factor:5.3f}, max late {sim.max_lateness * 1e3:6.2f} ms, "
        f"CPU {cpu:5.1f} % "
        f"| flooder written/connections/s: {flood_out.strip() or '-'} "
        f"| hub malformed {hub_stats.malformed}, garbage clients {hub_stats.garbage_clients}, "
        f"frames in {hub_stats.frames_in}, throttled {hub_stats.throttled}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--scenarios",
        nargs="+",
        default=["baseline", "empty-300k", "badsend-1M", "empty-1M", "valid-100k", "valid20k-5"],
    )
    parser.add_argument("--keep-garbage", action="store_true", help="no garbage disconnect")
    parser.add_argument("--client-rate", type=float, default=8000.0, help="[1/s] hub's max_client_rate")
    parser.add_argument("--limit", type=float, default=120.0, help="[s] longest flood")
    args = parser.parse_args()
    print(describe_machine(f"load average {os.getloadavg()[0]:.2f}"))
    print("command:", " ".join([os.path.basename(sys.executable), *sys.argv]))
    for name in args.scenarios:
        run(name, args.keep_garbage, args.client_rate, args.limit)


if __name__ == "__main__":
    main()
