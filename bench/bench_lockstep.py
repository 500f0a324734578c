"""Lock step on the full stack: two runs of the same command, the same recorded physics?

Run: ``.venv/bin/python bench/bench_lockstep.py [--duration 12] [--busy]`` from the checkout
(after ``make install``). It runs ``finger-stack --lockstep`` twice (the second with one core
kept busy by another program when ``--busy``), reads ``/sim/contact_wrench`` and
``/sim/joint_states`` from both bags with the official mcap reader, and compares them on every
stamp both bags hold (the recorder may miss the first samples of one run): the count of
common samples and the largest difference of any value.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "bench"))
from machine import describe_machine  # noqa: E402

TOPICS = ("/sim/contact_wrench", "/sim/joint_states")


def load(run: Path, topic: str) -> dict[int, tuple[float, ...]]:
    """Stamp [ns] -> values of ``topic`` in the run's bag."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[int, tuple[float, ...]] = {}
    for path in sorted((run / "bag").glob("*.mcap")):
        with path.open("rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _, _, _, m in reader.iter_decoded_messages(topics=[topic]):
                stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                if topic == "/sim/contact_wrench":
                    w = m.wrench
                    out[stamp] = (w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z)
                else:
                    out[stamp] = (*m.position, *m.velocity, *m.effort)
    return out


def run(out: Path, duration: float, busy: bool) -> int:
    argv = [str(REPO / ".venv" / "bin" / "finger-stack"), "--lockstep", "--duration", str(duration),
            "--output", str(out)]
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if busy else None
    try:
        return subprocess.run(argv, capture_output=True, text=True, check=False).returncode
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--duration", type=float, default=12.0, help="[s] of simulated time per run (default 12)"
    )
    parser.add_argument("--busy", action="store_true", help="keep one core busy during the second run")
    args = parser.parse_args()
    print(f"machine: {describe_machine()}")
    print(f"command: {' '.join(sys.argv)}")
    folder = Path(tempfile.mkdtemp(prefix="bench_lockstep_"))
    codes = [run(folder / "a", args.duration, False), run(folder / "b", args.duration, args.busy)]
    print(f"runs in {folder}: exit {codes[0]}, {codes[1]}")
    for topic in TOPICS:
        a, b = load(folder / "a", topic), load(folder / "b", topic)
        common = sorted(set(a) & set(b))
        diffs = (max(abs(x - y) for x, y in zip(a[s], b[s], strict=True)) for s in common)
        diff = max(diffs, default=float("nan"))
        span = (common[-1] - common[0]) * 1e-9 if common else 0.0
        print(f"{topic:22s} samples {len(a):5d} / {len(b):5d}, common {len(common):5d} over {span:5.2f} s, "
              f"max |difference| {diff:.3g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
