"""``finger-bag``: offline bag tools (no ROS needed).

Commands::

    finger-bag info BAG [--json]
    finger-bag reindex BAG [--dry-run]
    finger-bag controller-replay BAG [--params FILE ...] [--node NAME] [--tolerance N*m]
        (exact when the bag has the controller's /compliance_controller/cycle_input record)
    finger-bag plot BAG [--out DIR] [--target-force N] [--band N]

Exit status: 0 on success, 1 when ``controller-replay`` finds a difference beyond the
tolerance, 2 on an error (message on stderr).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from finger_sim.errors import BagError

NS = 1e9


def bag_info(path: Path) -> dict[str, Any]:
    """Topics (type, count, offered QoS), counts, duration [s], start/end [ns], storage, files.

    Raises:
        BagError: the bag cannot be opened (no metadata.yaml: run ``reindex``).
    """
    from finger_sim.bags.reindex import storage_files
    from finger_sim.bags.series import open_reader

    storage, paths = storage_files(path)
    reader = open_reader(path)
    try:
        topics: dict[str, dict[str, Any]] = {}
        for c in reader.connections:
            entry = topics.setdefault(c.topic, {"type": c.msgtype, "count": 0, "qos": []})
            entry["count"] += int(c.msgcount)
            for q in getattr(c.ext, "offered_qos_profiles", []) or []:
                policies = (q.reliability, q.durability, q.history)
                desc = "/".join(x.name.lower() for x in policies) + f":{q.depth}"
                if desc not in entry["qos"]:
                    entry["qos"].append(desc)
        count = int(reader.message_count)
        return {
            "path": str(path),
            "storage": storage.value,
            "files": [p.name for p in paths],
            "messages": count,
            "duration_s": (int(reader.duration) / NS) if count else 0.0,
            "start_ns": int(reader.start_time) if count else 0,
            "end_ns": int(reader.end_time) if count else 0,
            "topics": topics,
        }
    finally:
        reader.close()


def format_info(info: dict[str, Any]) -> str:
    """:func:`bag_info` as the text ``finger-bag info`` prints."""
    lines = [
        f"bag:       {info['path']}",
        f"storage:   {info['storage']}  files: {', '.join(info['files'])}",
        f"duration:  {info['duration_s']:.3f} s",
        f"start:     {info['start_ns'] / NS:.6f} s since the epoch",
        f"messages:  {info['messages']}",
        "topics:",
    ]
    width = max((len(t) for t in info["topics"]), default=0)
    for name, t in sorted(info["topics"].items()):
        lines.append(f"  {name:<{width}}  {t['count']:>9}  {t['type']}  [{', '.join(t['qos'])}]")
    return "\n".join(lines)


def _cmd_info(args: argparse.Namespace) -> int:
    info = bag_info(Path(args.bag))
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return 0


def _cmd_reindex(args: argparse.Namespace) -> int:
    from finger_sim.bags.reindex import reindex

    report = reindex(Path(args.bag), dry_run=args.dry_run)
    for f in report.files:
        if f.removed:
            verb = "would remove" if args.dry_run else "removed"
            print(f"{f.path}: {verb} (empty, unfinished last file: no complete message)")
            continue
        state = "complete" if f.was_complete else "recovered"
        extra = f", left out {f.dropped_bytes} torn bytes" if f.dropped_bytes else ""
        print(f"{f.path}: {state}, {f.messages} messages{extra}")
    for topic, n in sorted(report.topics.items()):
        print(f"  {topic}: {n}")
    print(
        f"{report.messages} messages in {len(report.files)} file(s)"
        + ("" if report.metadata_path is None else f"; wrote {report.metadata_path}")
    )
    return 0


def _cmd_controller_replay(args: argparse.Namespace) -> int:
    from finger_sim.bags.controller_replay import (
        CYCLE_INPUT,
        compare_controller,
        has_cycle_record,
        make_controller,
        replay_recorded,
    )

    bag = Path(args.bag)
    if has_cycle_record(bag) and not args.params:
        tolerance = 1e-6 if args.tolerance is None else args.tolerance
        result = replay_recorded(bag, tolerance=tolerance)
        print(f"exact replay of {CYCLE_INPUT} with the recorded settings and changes")
    else:
        files = [Path(p) for p in args.params] if args.params else _default_params()
        tolerance = 1e-3 if args.tolerance is None else args.tolerance
        result = compare_controller(bag, make_controller(files, args.node), tolerance=tolerance)
        print(f"approximate replay of /joint_states with the settings of {', '.join(map(str, files))}")
    names = ("tau_1", "tau_3", "tau_4", "tau_5")
    print(f"{result.updates} controller updates, {result.commands} recorded commands compared")
    for name, rms, mx in zip(names, result.rms, result.max_abs, strict=True):
        print(f"  {name}: rms {rms:.3e} N*m, max {mx:.3e} N*m")
    print(("PASS" if result.passed else "FAIL") + f" (tolerance {result.tolerance:g} N*m)")
    return 0 if result.passed else 1


def _default_params() -> list[Path]:
    from finger_control.params_file import default_config_dir

    config = default_config_dir()
    return [p for p in (config / "finger.yaml", config / "controller.yaml") if p.is_file()]


def _cmd_plot(args: argparse.Namespace) -> int:
    from finger_sim.bags.plot import plot_bag

    out = Path(args.out) if args.out else Path(args.bag) / "plots"
    result = plot_bag(Path(args.bag), out, target_force=args.target_force, band=args.band)
    for path in result.written:
        print(f"wrote {path}")
    for name, reason in result.skipped.items():
        print(f"skipped {name}: {reason}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The ``finger-bag`` argument parser."""
    parser = argparse.ArgumentParser(
        prog="finger-bag", description="Offline tools for the finger's rosbag2 bags."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("info", help="topics, types, counts, duration, storage")
    p.add_argument("bag")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_info)
    p = sub.add_parser("reindex", help="recover a bag whose recorder was killed (metadata, MCAP summary)")
    p.add_argument("bag")
    p.add_argument("--dry-run", action="store_true", help="report only")
    p.set_defaults(func=_cmd_reindex)
    p = sub.add_parser("controller-replay", help="re-run the controller core over recorded sensor data")
    p.add_argument("bag")
    p.add_argument(
        "--params",
        action="append",
        help="params file (repeatable; default config/finger.yaml and config/controller.yaml); "
        "given: the approximate replay over /joint_states even when the bag has the exact record",
    )
    p.add_argument("--node", default="compliance_controller", help="node section of the params files")
    p.add_argument(
        "--tolerance",
        type=float,
        default=None,
        help="accepted torque difference [N*m] (default 1e-6 exact, 1e-3 approximate)",
    )
    p.set_defaults(func=_cmd_controller_replay)
    p = sub.add_parser("plot", help="PNG figures: contact force, tip path, torques, stiffness")
    p.add_argument("bag")
    p.add_argument("--out", help="output folder (default BAG/plots)")
    p.add_argument("--target-force", type=float, default=3.0, help="target normal force [N]")
    p.add_argument("--band", type=float, default=0.3, help="half-width of the target band [N]")
    p.set_defaults(func=_cmd_plot)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``finger-bag``; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except BagError as err:
        print(f"finger-bag: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
