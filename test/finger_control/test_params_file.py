"""finger_control.params_file: ROS 2 params files read without ROS."""

from __future__ import annotations

from pathlib import Path

import pytest

from finger_control.errors import ParamsFileError
from finger_control.params_file import default_config_dir, load_params, require


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def test_flattens_nested_names_and_merges_node_over_wildcard(tmp_path: Path) -> None:
    f = _write(tmp_path / "a.yaml", """
/**:
  ros__parameters:
    geometry: {l1: 0.05, l2: 0.07}
    rate: 100
node_x:
  ros__parameters:
    rate: 500
    gains: {p: [1.0, 2.0]}
""")
    assert load_params(f) == {"geometry.l1": 0.05, "geometry.l2": 0.07, "rate": 100}
    merged = load_params(f, "node_x")
    assert merged["rate"] == 500
    assert merged["gains.p"] == [1.0, 2.0]
    assert load_params(f, "/node_x")["rate"] == 500


def test_later_files_win(tmp_path: Path) -> None:
    a = _write(tmp_path / "a.yaml", "/**:\n  ros__parameters:\n    v: 1\n")
    b = _write(tmp_path / "b.yaml", "/**:\n  ros__parameters:\n    v: 2\n")
    assert load_params([a, b])["v"] == 2
    assert load_params([b, a])["v"] == 1


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[1, 2]", "must map"),
        ("/**:\n  nothing: 1\n", "ros__parameters"),
        ("/**: {ros__parameters: {a: [1, }", "not valid YAML"),
    ],
)
def test_bad_files_raise_params_file_error(tmp_path: Path, text: str, match: str) -> None:
    f = _write(tmp_path / "bad.yaml", text)
    with pytest.raises(ParamsFileError, match=match):
        load_params(f)


def test_missing_file_is_a_value_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="cannot read"):
        load_params(tmp_path / "nope.yaml")


def test_require_names_the_missing_parameter() -> None:
    assert require({"a": 1}, "a") == 1
    with pytest.raises(ParamsFileError, match=r"'geometry\.l9'"):
        require({}, "geometry.l9", "finger.yaml")


def test_default_config_dir_is_the_checkouts(config_dir: Path) -> None:
    assert default_config_dir() == config_dir
    assert "geometry.l1" in load_params(default_config_dir() / "finger.yaml")
