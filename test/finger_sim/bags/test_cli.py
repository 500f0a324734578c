"""``finger-bag info`` and ``plot`` (no ROS)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from finger_sim.bags.cli import bag_info, main
from finger_sim.bags.plot import plot_bag, stiffness_figure
from finger_sim.bags.series import layout_labels, read_series
from finger_sim.bags.synth import STACK_TOPICS, STIFFNESS_LABELS, write_synthetic_bag
from finger_sim.bags.writer import StorageId

PNG = b"\x89PNG\r\n\x1a\n"
N_CTL = 100  # control cycles in the controller-replay bags


@pytest.fixture(scope="module")
def stack_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cli") / "stack"
    write_synthetic_bag(path, storage=StorageId.SQLITE3, duration=0.5, rate=200.0)
    return path


def test_info_lists_topics_types_counts_duration_storage(
    stack_bag: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    info = bag_info(stack_bag)
    assert info["storage"] == "sqlite3" and info["files"] == ["stack_0.db3"]
    assert info["messages"] == 9 * 100
    assert info["duration_s"] == pytest.approx(0.495 + 0.00023, abs=1e-5)
    assert {t: v["type"] for t, v in info["topics"].items()} == {k: v[0] for k, v in STACK_TOPICS.items()}
    assert all(v["count"] == 100 for v in info["topics"].values())
    assert info["topics"]["/finger/effort_command"]["qos"] == ["reliable/volatile/keep_last:10"]
    assert main(["info", str(stack_bag)]) == 0
    text = capsys.readouterr().out
    assert "storage:   sqlite3" in text and "messages:  900" in text
    assert "/ft_sensor/wrench" in text and "geometry_msgs/msg/WrenchStamped" in text
    assert main(["info", str(stack_bag), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["messages"] == 900


def test_info_on_an_unclosed_bag_points_to_reindex(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "open"
    write_synthetic_bag(path, duration=0.01, rate=200.0)
    (path / "metadata.yaml").unlink()
    assert main(["info", str(path)]) == 2
    assert "reindex" in capsys.readouterr().err


def test_plot_writes_the_four_figures(
    stack_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "plots"
    assert main(["plot", str(stack_bag), "--out", str(out), "--target-force", "3", "--band", "0.2"]) == 0
    names = sorted(p.name for p in out.glob("*.png"))
    assert names == ["contact_force.png", "stiffness.png", "tip_path.png", "torques.png"]
    for p in out.glob("*.png"):
        data = p.read_bytes()
        assert data[:8] == PNG and len(data) > 5_000
    assert "skipped" not in capsys.readouterr().out


def test_plot_skips_figures_without_data(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "joints_only"
    write_synthetic_bag(path, duration=0.05, rate=200.0, topics=["/joint_states", "/finger/effort_command"])
    assert main(["plot", str(path)]) == 0
    assert [p.name for p in (path / "plots").glob("*.png")] == ["torques.png"]
    out = capsys.readouterr().out
    assert "skipped contact_force" in out and "skipped stiffness" in out


def test_series_values_and_labels(stack_bag: Path) -> None:
    s = read_series(stack_bag)
    assert s.torques.v.shape == (100, 4) and s.torques.labels == ("tau_1", "tau_3", "tau_4", "tau_5")
    assert s.stiffness.labels == STIFFNESS_LABELS and s.stiffness.v.shape == (100, 13)
    assert s.stiffness.units == ("N/m",) * 8 + ("N*m/rad",) * 4 + ("",)  # then "commanding" (0/1)
    assert s.force.v[-1, 1] == pytest.approx(3.0 * (1 - math.exp(-0.495 / 0.3)))
    assert s.tip.t[0] > 0.0 and s.tip.v[0, 0] == pytest.approx(0.02)


def test_layout_labels_and_units() -> None:
    assert layout_labels(["a", "b [N]"], 2) == (("a", "b"), ("", "N"))
    assert layout_labels(["joint1,joint3,joint4,joint5 [N*m]"], 4) == (
        ("joint1", "joint3", "joint4", "joint5"),
        ("N*m",) * 4,
    )
    assert layout_labels(["K_xx [N/m],k_joint1 [N*m/rad]"], 2) == (("K_xx", "k_joint1"), ("N/m", "N*m/rad"))
    assert layout_labels(["a,b"], 3) == ((), ())
    assert layout_labels([], 3) == ((), ())
    assert layout_labels(["a,,c"], 3) == ((), ())


def _axes_content(fig: Any) -> list[tuple[str, list[str]]]:
    return [(ax.get_ylabel(), [line.get_label() for line in ax.get_lines()]) for ax in fig.axes]


def test_stiffness_figure_names_the_series_from_the_layout_one_axis_per_unit(stack_bag: Path) -> None:
    import matplotlib.pyplot as plt

    fig = stiffness_figure(read_series(stack_bag).stiffness)
    try:
        assert _axes_content(fig) == [
            ("stiffness [N/m]", list(STIFFNESS_LABELS[:8])),
            ("stiffness [N*m/rad]", list(STIFFNESS_LABELS[8:12])),
            ("stiffness", ["commanding"]),  # 1 while commanding (the realised values are NaN at 0)
        ]
        styles = {line.get_label(): line.get_linestyle() for line in fig.axes[0].get_lines()}
        assert styles["K_desired_yy"] == "--" and styles["K_realised_yy"] == "-"
    finally:
        plt.close(fig)


def test_stiffness_series_names_come_from_the_message(tmp_path: Path) -> None:
    """Labels the plot code has never seen: they must be read from the bag's messages."""
    import matplotlib.pyplot as plt

    from finger_sim.bags.msgtypes import TypeResolver, make_qos
    from finger_sim.bags.writer import BagWriter, TopicSpec

    resolver = TypeResolver()
    ts = resolver.typestore
    Dim, Layout = ts.types["std_msgs/msg/MultiArrayDimension"], ts.types["std_msgs/msg/MultiArrayLayout"]
    Array = ts.types["std_msgs/msg/Float64MultiArray"]
    path = tmp_path / "odd_labels"
    with BagWriter(path) as bag:
        tid = bag.add_topic(
            TopicSpec(
                "/compliance_controller/stiffness",
                resolver.resolve("std_msgs/msg/Float64MultiArray"),
                (make_qos(reliable=False),),
            )
        )
        for i in range(5):
            layout = Layout([Dim("alpha [N/m],beta [N/m],gamma [N*m/rad]", 3, 3)], 0)
            msg = Array(layout, np.array([1.0 + i, 2.0, 0.5]))
            bag.write(tid, 1_000_000_000 + i * 1_000_000, bytes(ts.serialize_cdr(msg, Array.__msgtype__)))
    fig = stiffness_figure(read_series(path).stiffness)
    try:
        assert _axes_content(fig) == [
            ("stiffness [N/m]", ["alpha", "beta"]),
            ("stiffness [N*m/rad]", ["gamma"]),
        ]
    finally:
        plt.close(fig)
    result = plot_bag(path, tmp_path / "plots")
    assert [p.name for p in result.written] == ["stiffness.png"]


def test_synthetic_stiffness_labels_are_the_controllers() -> None:
    pytest.importorskip("rclpy")
    from finger_control.compliance_controller_node import STIFFNESS_LABELS as CONTROLLER_LABELS

    assert tuple(CONTROLLER_LABELS) == STIFFNESS_LABELS


def _controller_bag(path: Path, perturb: float) -> None:
    """A bag whose commands a controller core computed from its joint states and wrench
    (as the live controller would), plus ``perturb`` N*m on tau_3."""
    import numpy as np

    from finger_sim.bags.controller_replay import make_controller
    from finger_sim.bags.msgtypes import TypeResolver, make_qos
    from finger_sim.bags.writer import BagWriter, TopicSpec

    resolver = TypeResolver()
    ts = resolver.typestore
    T = ts.types
    live = make_controller([Path(__file__).resolve().parents[3] / "config" / "finger.yaml"])
    with BagWriter(path) as bag:
        ids = {
            name: bag.add_topic(TopicSpec(name, resolver.resolve(mt), (make_qos(reliable=True),)))
            for name, mt in (
                ("/joint_states", "sensor_msgs/msg/JointState"),
                ("/ft_sensor/wrench", "geometry_msgs/msg/WrenchStamped"),
                ("/finger/effort_command", "std_msgs/msg/Float64MultiArray"),
            )
        }
        t0 = 1_700_000_000_000_000_000
        header = T["std_msgs/msg/Header"](T["builtin_interfaces/msg/Time"](0, 0), "")
        for i in range(N_CTL):
            t_ns = t0 + i * 1_000_000
            q = live.finger.inverse((0.03 + 0.01 * i / N_CTL, 0.08))
            fy = 0.01 * i
            w = T["geometry_msgs/msg/Wrench"](
                T["geometry_msgs/msg/Vector3"](0.0, fy, 0.0), T["geometry_msgs/msg/Vector3"](0.0, 0.0, 0.0)
            )
            ws = T["geometry_msgs/msg/WrenchStamped"](header, w)
            bag.write(ids["/ft_sensor/wrench"], t_ns, ts.serialize_cdr(ws, ws.__msgtype__))
            names = ["joint1", "joint2", "joint3", "joint4", "joint5"]
            js = T["sensor_msgs/msg/JointState"](header, names, np.array(q), np.zeros(5), np.zeros(0))
            bag.write(ids["/joint_states"], t_ns + 10_000, ts.serialize_cdr(js, js.__msgtype__))
            tau = live.update([q[0], q[2], q[3], q[4]], [0.0] * 4, (0.0, fy), i * 0.001)
            tau = np.asarray(tau, dtype=float) + np.array([0.0, perturb, 0.0, 0.0])
            cmd = T["std_msgs/msg/Float64MultiArray"](T["std_msgs/msg/MultiArrayLayout"]([], 0), tau)
            bag.write(ids["/finger/effort_command"], t_ns + 200_000, ts.serialize_cdr(cmd, cmd.__msgtype__))


def test_controller_replay_passes_on_its_own_commands_and_catches_a_change(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("finger_control.controller")
    config = Path(__file__).resolve().parents[3] / "config" / "finger.yaml"
    same, changed = tmp_path / "same", tmp_path / "changed"
    _controller_bag(same, 0.0)
    _controller_bag(changed, 0.01)
    assert main(["controller-replay", str(same), "--params", str(config), "--tolerance", "1e-9"]) == 0
    out = capsys.readouterr().out
    assert f"{N_CTL} controller updates, {N_CTL} recorded commands compared" in out and "PASS" in out
    assert main(["controller-replay", str(changed), "--params", str(config), "--tolerance", "1e-3"]) == 1
    out = capsys.readouterr().out
    assert "FAIL" in out and "tau_3: rms 1.000e-02 N*m" in out
    assert main(["controller-replay", str(tmp_path / "missing")]) == 2
