"""Where a node's parameter values come from (finger_control.ros_args, pure)."""

from __future__ import annotations

from pathlib import Path

import pytest

from finger_control.errors import ParamsFileError
from finger_control.ros_args import collect_sources, last_source, override_source, ros_arguments


def test_only_the_ros_args_part_counts() -> None:
    argv = [
        "prog",
        "--params-file",
        "no.yaml",
        "--ros-args",
        "--params-file",
        "a.yaml",
        "-r",
        "x:=y",
        "-p",
        "k:=1",
        "--param",
        "n:m:=2",
        "--",
        "-p",
        "ignored:=3",
    ]
    assert ros_arguments(argv) == (["a.yaml"], ["k:=1", "n:m:=2"])


def test_sources_remember_file_section_and_order(tmp_path: Path) -> None:
    first = tmp_path / "a.yaml"
    first.write_text("/**:\n  ros__parameters:\n    g: {l1: 0.05}\ndrv:\n  ros__parameters:\n    t: 0.05\n")
    second = tmp_path / "b.yaml"
    second.write_text("/drv:\n  ros__parameters:\n    t: 1e3\n")
    sources = collect_sources(
        [
            "x",
            "--ros-args",
            "--params-file",
            str(first),
            "--params-file",
            str(second),
            "-p",
            "t:=0.2",
            "-p",
            "other:t:=9",
        ]
    )
    assert [(s.name, s.value, s.node) for s in sources] == [
        ("g.l1", 0.05, None),
        ("t", 0.05, "drv"),
        ("t", 1000.0, "drv"),
        ("t", 0.2, None),
        ("t", 9, "other"),
    ]
    assert sources[2].origin == f"{second}, section /drv"
    chosen = last_source(sources, "drv", "t")
    assert chosen is not None and chosen.value == 0.2 and chosen.from_command_line  # -p over files
    files_only = last_source(sources[:3], "drv", "t")
    assert files_only is not None and files_only.value == 1000.0


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("- a\n- b\n", "must map node names"),
        ("n:\n  params: {}\n", "no 'ros__parameters'"),
        ("n:\n  ros__parameters: [1]\n", "is not a mapping"),
        ("a: [1\n", "not valid YAML (line 2)"),
    ],
)
def test_malformed_params_files_say_why_in_one_line(tmp_path: Path, text: str, words: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ParamsFileError, match=r"bad\.yaml") as err:
        collect_sources(["x", "--ros-args", "--params-file", str(path)])
    assert words in str(err.value) and "\n" not in str(err.value)


def test_a_missing_params_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(ParamsFileError, match=r"cannot read params file .*none\.yaml: No such file"):
        collect_sources(["x", "--ros-args", "--params-file", str(tmp_path / "none.yaml")])


def test_overrides_are_yaml_as_for_rcl() -> None:
    assert override_source("bus_kwargs:=''").value == ""
    with pytest.raises(ParamsFileError, match="empty value"):
        override_source("bus_kwargs:=")
    assert override_source("k:=800").value == 800
    assert override_source("k:=8e2").value == 800.0
    assert override_source("faults:=['a b', c]").value == ["a b", "c"]
    with pytest.raises(ParamsFileError, match="expected name:=value"):
        override_source("k=1")
    with pytest.raises(ParamsFileError, match="a mapping is not a parameter value"):
        override_source('bus_kwargs:={"host": "h"}')


def test_mixed_lists_are_refused_before_rcl_would(tmp_path: Path) -> None:
    path = tmp_path / "mixed.yaml"
    path.write_text("n:\n  ros__parameters:\n    weights: [1, 2.5]\n")
    with pytest.raises(ParamsFileError, match=r"weights = \[1, 2.5\].*one type"):
        collect_sources(["x", "--ros-args", "--params-file", str(path)])
    with pytest.raises(ParamsFileError, match="one type"):
        override_source("weights:=[1.0, 'a']")
    assert override_source("weights:=[1.0, 2.5]").value == [1.0, 2.5]
