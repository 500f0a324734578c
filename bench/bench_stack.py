"""Benchmark of the main job's control loop: does the command answer its feedback cycle?

Run: ``.venv/bin/python bench/bench_stack.py [--duration 30] [--layouts one_process,separate]
[--rates 500,1000] [--loads quiet,busy]`` from the checkout (after ``make install``).

For every case it runs ``finger-stack`` (real time, not lock step) for ``--duration``
seconds and, next to it, a sniffer on the simulator's CAN hub: a stock python-can
``socketcand`` client that sees every frame with the hub's own time stamps. From the
wire it counts:

* ``cycles``: feedback cycles the bridge sent (frames 0x181);
* ``missed``: cycles whose command did not reach the hub before the next cycle's
  feedback (the plant then steps on an older command);
* latency p50 / p99 / max: hub time from a cycle's 0x181 to the first command after it
  (for the cycles that were answered in time);
* ``zero-torque``: command frames with every drive enabled and every torque 0 once the
  soft start is over (dropped torque);
* bus load: the worst-case bits of every frame (docs/can_protocol.md) per second at 1 Mbit/s.

From the run: the driver faults (``/diagnostics``), the CPU of each process (% of one
core, from ``/proc``), and the wall experiment's ground-truth force error (the run's own
verdict, ``finger_sim.run_check``). ``busy`` keeps one core busy with another program
(``python3 -c 'while True: pass'``) for the whole run.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "bench"))
from machine import describe_machine  # noqa: E402

FEEDBACK_LAST = 0x181
COMMAND = 0x100
CLK_TCK = os.sysconf("SC_CLK_TCK")
FRAME_LINE = re.compile(rb"< frame ([0-9A-Fa-f]+) \S+ ([0-9A-Fa-f]*) >")
SEND_LINE = re.compile(rb"< send ([0-9A-Fa-f]+) ([0-9A-Fa-f]+) ((?:[0-9A-Fa-f]+ ?)*)>")


def frame_bits(dlc: int) -> int:
    """Worst-case bits of a classic 11-bit frame with ``dlc`` bytes (bit stuffing included)."""
    return 8 * dlc + 47 + (34 + 8 * dlc - 1) // 4


@dataclass
class Wire:
    """What the sniffer saw."""

    feedback: list[float] = field(default_factory=list)
    commands: list[tuple[float, bool, bool]] = field(default_factory=list)  # stamp, all enabled, all zero
    bits: int = 0
    first: float = 0.0
    last: float = 0.0


def sniff(port: int, stop: threading.Event, wire: Wire) -> None:
    """Collect the hub's frames until ``stop``."""
    import logging

    import can

    from finger_driver.protocol import TorqueCommand, decode

    # python-can warns on every TCP read that splits a frame ("incomplete message"): noise here.
    logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)

    bus = can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=port, tcp_tune=True)
    try:
        while not stop.is_set():
            message = bus.recv(0.1)
            if message is None or message.is_error_frame:
                continue
            stamp = float(message.timestamp)
            wire.first = wire.first or stamp
            wire.last = stamp
            wire.bits += frame_bits(message.dlc)
            if message.arbitration_id == FEEDBACK_LAST:
                wire.feedback.append(stamp)
            elif message.arbitration_id == COMMAND:
                try:
                    command = decode(COMMAND, bytes(message.data))
                except ValueError:
                    continue
                assert isinstance(command, TorqueCommand)
                wire.commands.append((stamp, all(command.enabled), all(t == 0.0 for t in command.torques)))
    finally:
        bus.shutdown()


def read_capture(path: Path, hub_port: int) -> Wire:
    """The wire from a ``tcpdump`` capture of the hub's TCP port (kernel time stamps).

    Commands are the ``< send 100 ... >`` lines the driver wrote to the hub; feedback
    and every other bridge frame are the ``< frame ... >`` lines the hub wrote to the
    driver's connection (the one commands come from), each stamped with the time its
    TCP segment went through the loopback interface: no hub client is added, and the
    hub's own thread scheduling does not enter the stamps."""
    from finger_driver.protocol import TorqueCommand, decode

    data = path.read_bytes()
    linktype = struct.unpack_from("<I", data, 20)[0]
    link = {1: 14, 113: 16, 0: 4}.get(linktype, 14)  # Ethernet (lo), Linux cooked, BSD null
    segments: list[tuple[float, int, int, bytes]] = []
    off = 24
    while off + 16 <= len(data):
        sec, usec, incl, _ = struct.unpack_from("<IIII", data, off)
        packet = data[off + 16: off + 16 + incl]
        off += 16 + incl
        ip = packet[link:]
        if len(ip) < 20 or ip[0] >> 4 != 4 or ip[9] != 6:
            continue
        tcp = ip[(ip[0] & 15) * 4:]
        sport, dport = struct.unpack_from(">HH", tcp, 0)
        payload = tcp[(tcp[12] >> 4) * 4:]
        if payload:
            segments.append((sec + usec * 1e-6, sport, dport, payload))
    driver = next((sport for _, sport, dport, pay in segments
                   if dport == hub_port and b"< send 100 " in pay), None)
    wire = Wire()
    for stamp, sport, dport, payload in segments:
        if sport == hub_port and dport == driver:
            for match in FRAME_LINE.finditer(payload):
                wire.first = wire.first or stamp
                wire.last = stamp
                wire.bits += frame_bits(len(match.group(2)) // 2)
                if int(match.group(1), 16) == FEEDBACK_LAST:
                    wire.feedback.append(stamp)
        elif dport == hub_port and sport == driver:
            for match in SEND_LINE.finditer(payload):
                body = bytes(int(b, 16) for b in match.group(3).split())
                wire.bits += frame_bits(len(body))
                if int(match.group(1), 16) != COMMAND:
                    continue
                try:
                    command = decode(COMMAND, body)
                except ValueError:
                    continue
                assert isinstance(command, TorqueCommand)
                wire.commands.append((stamp, all(command.enabled), all(t == 0.0 for t in command.torques)))
    return wire


def analyse(wire: Wire, soft_start: float, rate: float) -> dict[str, float]:
    """Cycles, missed cycles, latencies and dropped-torque frames from the wire.

    A missed cycle is put down to the bridge (``short``: the next feedback came less
    than 0.9 nominal periods after it) or to the host (``slow``: its answer took a
    nominal period or more); a cycle can be both."""
    fb = np.array(wire.feedback)
    cmd = np.array([c[0] for c in wire.commands])
    if fb.size < 3 or cmd.size == 0:
        return {"cycles": float(fb.size)}
    enabled = [c for c in wire.commands if c[1]]
    start = enabled[0][0] if enabled else cmd[0]
    fb = fb[(fb >= start) & (fb <= cmd[-1])]  # from the first enabled command to the last: the loop closed
    nxt = np.searchsorted(cmd, fb, side="right")  # first command after each feedback
    have = nxt < cmd.size
    latency = np.where(have, cmd[np.minimum(nxt, cmd.size - 1)] - fb, np.inf)
    period = np.append(np.diff(fb), np.inf)
    in_time = latency < period
    lat = latency[in_time]
    nominal = 1.0 / rate
    missed = ~in_time[:-1]
    zero = sum(1 for c in enabled if c[2] and c[0] > start + soft_start)
    span = wire.last - wire.first
    return {
        "cycles": float(fb.size),
        "missed": float(missed.sum()),
        "short": float((missed & (period[:-1] < 0.9 * nominal)).sum()),
        "slow": float((missed & (latency[:-1] >= nominal)).sum()),
        "p50": float(np.percentile(lat, 50)) * 1e3 if lat.size else float("nan"),
        "p99": float(np.percentile(lat, 99)) * 1e3 if lat.size else float("nan"),
        "max": float(lat.max()) * 1e3 if lat.size else float("nan"),
        "zero": float(zero),
        "load": 100.0 * wire.bits / max(span, 1e-9) / 1e6,
    }


def late_answers(bag: Path) -> float | None:
    """The simulator's count of plant steps that ran on an older command than the one
    answering their feedback (``late_answers`` of its last ``/diagnostics``), or ``None``."""
    try:
        from finger_sim.bags.series import iter_decoded
        last = None
        for item in iter_decoded(bag, ["/diagnostics"]):
            for status in item.msg.status:
                for kv in status.values:
                    if kv.key == "late_answers":
                        last = float(kv.value)
        return last
    except Exception:  # an unreadable bag: the column says nan
        return None


def cpu_seconds(pid: int) -> float | None:
    """utime + stime of a process [s] (None when it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def children(pid: int) -> dict[str, int]:
    """The stack's processes by their module name."""
    argv = ["ps", "-o", "pid=,args=", "--ppid", str(pid)]
    out = subprocess.run(argv, capture_output=True, text=True, check=False).stdout
    found = {}
    for line in out.splitlines():
        child, _, args = line.strip().partition(" ")
        match = re.search(r"-m (\S+)", args)
        if match:
            found[match.group(1).rsplit(".", 1)[-1]] = int(child)
    return found


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def run_case(layout: str, rate: float, load: str, duration: float, keep: Path, *,
             sets: list[str], source: str) -> dict[str, object]:
    """One run of the stack with the sniffer (or ``tcpdump``); returns the figures."""
    port = free_port()
    out = keep / f"{layout}_{int(rate)}_{load}"
    capture = keep / f"{out.name}.pcap"
    dump = None
    if source == "tcpdump":
        dump = subprocess.Popen(["tcpdump", "-Z", "root", "-i", "lo", "-s", "512", "-B", "16384",
                                 "-w", str(capture), "tcp", "port", str(port)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        time.sleep(1.0)  # listening before the hub opens
    argv = [str(REPO / ".venv" / "bin" / "finger-stack"), "--duration", str(duration), "--output", str(out),
            "--cycle-rate", str(rate), "--hub-port", str(port), "--real-time"]
    if layout == "separate":
        argv.append("--separate-processes")
    for item in sets:
        argv += ["--set", item]
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if load == "busy" else None
    wire, stop = Wire(), threading.Event()
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    stack = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    sniffer: threading.Thread | None = None
    cpu0: dict[str, float] = {}
    t0 = time.monotonic()
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                time.sleep(0.05)
        if dump is None:
            sniffer = threading.Thread(target=sniff, args=(port, stop, wire), daemon=True)
            sniffer.start()
        time.sleep(3.0)  # every process up
        procs = children(stack.pid)
        t0 = time.monotonic()
        cpu0 = {name: c for name, pid in procs.items() if (c := cpu_seconds(pid)) is not None}
        last = {name: (c, t0) for name, c in cpu0.items()}
        end = t0 + max(0.0, duration - 4.0)
        # Read while the processes live: a run that faults ends early, and a process that is
        # gone has no CPU time to read (the table showed negative figures for such runs).
        while time.monotonic() < end and stack.poll() is None:
            time.sleep(0.5)
            for name, pid in procs.items():
                used = cpu_seconds(pid)
                if used is not None and name in last:
                    last[name] = (used, time.monotonic())
        cpu = {name: 100.0 * (used - cpu0[name]) / (at - t0) for name, (used, at) in last.items() if at > t0}
        printed, _ = stack.communicate(timeout=duration + 120.0)
    finally:
        stop.set()
        if sniffer is not None:
            sniffer.join(2.0)
        if hog is not None:
            hog.send_signal(signal.SIGKILL)
            hog.wait()
        if dump is not None:
            dump.send_signal(signal.SIGINT)
            dump.wait(10.0)
        if stack.poll() is None:
            stack.kill()
    if dump is not None:
        wire = read_capture(capture, port)
    np.savez(out / "wire.npz", feedback=np.array(wire.feedback),
             commands=np.array([c[0] for c in wire.commands]))  # hub stamps [s], for a closer look
    figures: dict[str, object] = dict(analyse(wire, soft_start=0.1, rate=rate))
    figures["cpu"] = ", ".join(f"{k} {v:.0f}%" for k, v in sorted(cpu.items())) or "- (ended before read)"
    check = re.search(r"max error ([0-9.]+) N", printed)
    rms = re.search(r"RMS error ([0-9.]+) N", printed)
    figures["fmax"] = float(check.group(1)) if check else float("nan")
    figures["frms"] = float(rms.group(1)) if rms else float("nan")
    figures["faults"] = len(set(re.findall(r"driver fault: ([^;\n]+)", printed)))
    late = late_answers(out / "bag")
    cycles = float(figures.get("cycles", 0.0))  # type: ignore[arg-type]
    figures["plant_late"] = 100.0 * late / cycles if late is not None and cycles else float("nan")
    figures["exit"] = stack.returncode
    return figures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0, help="[s] per case (default 30)")
    parser.add_argument("--layouts", default="one_process,separate")
    parser.add_argument("--rates", default="500,1000", help="[Hz] CAN cycle rates")
    parser.add_argument("--loads", default="quiet,busy")
    parser.add_argument("--keep", type=Path, default=None,
                        help="folder for the runs (default: a temporary one)")
    parser.add_argument("--source", choices=("sniffer", "tcpdump"), default="sniffer",
                        help="the wire from a socketcand client on the hub (its time stamps; the issue's "
                        "method) or from tcpdump on loopback (kernel time stamps, no client added)")
    parser.add_argument("--set", action="append", default=[], metavar="NODE:PARAM=VALUE",
                        help="passed on to finger-stack (repeatable)")
    args = parser.parse_args()
    if args.source == "tcpdump" and shutil.which("tcpdump") is None:
        parser.error("--source tcpdump needs tcpdump (Debian: apt-get install tcpdump) and root")
    print(f"machine: {describe_machine()}; load average before: {os.getloadavg()[0]:.2f}")
    print(f"command: {' '.join(sys.argv)}")
    keep = args.keep or Path(tempfile.mkdtemp(prefix="bench_stack_"))
    keep.mkdir(parents=True, exist_ok=True)
    print(f"runs kept in {keep}")
    header = (f"{'layout':12s} {'rate':>5s} {'load':5s} {'cycles':>7s} {'missed':>7s} {'in time':>8s} "
              f"{'short':>6s} {'slow':>6s} "
              f"{'p50 ms':>7s} {'p99 ms':>7s} {'max ms':>7s} {'zeroT':>5s} {'faults':>6s} {'bus %':>6s} "
              f"{'Fmax N':>6s} {'Frms N':>6s} {'exit':>4s} {'late %':>6s}  "
              "cpu (% of a core)")
    print(header)
    for layout in args.layouts.split(","):
        for rate in (float(r) for r in args.rates.split(",")):
            for load in args.loads.split(","):
                f = run_case(layout, rate, load, args.duration, keep, sets=args.set, source=args.source)
                cycles = float(f.get("cycles", 0.0))  # type: ignore[arg-type]
                missed = float(f.get("missed", float("nan")))  # type: ignore[arg-type]
                share = 100.0 * (1.0 - missed / cycles) if cycles else float("nan")
                print(f"{layout:12s} {rate:5.0f} {load:5s} {cycles:7.0f} {missed:7.0f} {share:7.2f}% "
                      f"{f.get('short', float('nan')):6.0f} {f.get('slow', float('nan')):6.0f} "
                      f"{f.get('p50', float('nan')):7.3f} {f.get('p99', float('nan')):7.3f} "
                      f"{f.get('max', float('nan')):7.2f} {f.get('zero', float('nan')):5.0f} "
                      f"{f['faults']!s:>6s} {f.get('load', float('nan')):6.1f} {f['fmax']:6.2f} "
                      f"{f['frms']:6.3f} {f['exit']!s:>4s} {f.get('plant_late', float('nan')):6.2f}  "
                      f"{f['cpu']}", flush=True)
    print("missed: command reached the hub after the next cycle's feedback; in time = 1 - missed / cycles;")
    print("short: missed cycles whose next feedback came < 0.9 period later (the bridge caught up); "
          "slow: missed cycles answered a period or more late (the host)")
    print("latency: hub time from a cycle's 0x181 to its command, answered cycles only; "
          "Fmax/Frms: ground-truth |Fy - 3 N| while pressing")
    print("late %: the simulator's plant steps that ran on an older command than the answer to their "
          "feedback (it came after the next feedback's drain), per cycle on the wire")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
