"""A copy of the checkout's package sources for tests that pip-install them.

pip builds a local directory in place: setuptools leaves ``build/`` and
``*.egg-info`` next to setup.py, and a stale ``build/lib`` would go into the
next wheel. Tests install from a copy instead, so they neither leave files in
the checkout nor pick up what an earlier build left there.
"""

from __future__ import annotations

import shutil
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
_LEFTOVERS = shutil.ignore_patterns("build", "*.egg-info", "__pycache__", "*.pyc")


def copy_sources(dest: Path) -> Path:
    """Copy ``src/`` and ``config/`` (src/finger_control/config links to ../../config) under
    ``dest``; returns the copy's ``src/``."""
    for name in ("src", "config"):
        shutil.copytree(REPO / name, dest / name, symlinks=True, ignore=_LEFTOVERS)
    return dest / "src"
