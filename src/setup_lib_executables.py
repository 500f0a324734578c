"""Build helper the three setup.py files share: the ``ros2 run`` executables in
``lib/<pkg>/`` start with the interpreter that installs them.

Those executables are data files (pip puts console scripts in ``bin/`` and
ignores setup.cfg's ``install_scripts``), and data files are copied verbatim, so
their ``#!/usr/bin/env python3`` would pick whatever Python comes first on PATH.
Like pip's console scripts and colcon's ``setup.py install``, the install
command here writes ``sys.executable`` instead: the interpreter that runs
setup.py, which is pip's (``pip install`` runs the build backend with its own
interpreter, with or without build isolation) or colcon's. The same applies to
colcon's ``--symlink-install`` (its ``symlink_data`` command): a launcher becomes
a small file of its own instead of a link back to the source, while the modules
stay linked.

Not a module of any package: each setup.py imports it from ``src/`` (the packages
are built in place, by pip and by colcon).
"""

from __future__ import annotations

import os
import shlex
import sys
from distutils.cmd import Command
from distutils.command.install_data import install_data
from pathlib import Path

# Linux before 5.1 reads only the first 127 bytes of a "#!" line.
_MAX_SHEBANG = 127


def shebang(executable: str) -> str:
    """The first line(s) that run a script with ``executable``.

    A path with whitespace or too long for the kernel goes through /bin/sh, with
    lines that are also a Python string literal (the trick pip's launchers use).
    """
    line = f"#!{executable}\n"
    if len(line) <= _MAX_SHEBANG and not any(c.isspace() for c in executable):
        return line
    return f"#!/bin/sh\n'''exec' {shlex.quote(executable)} \"$0\" \"$@\"\n' '''\n"


def write_with_interpreter(path: Path, executable: str) -> bool:
    """Replace a Python shebang of the installed file ``path`` by ``executable``'s.

    A symlink (``--symlink-install``) is replaced by a file: the source stays as
    it is. Returns whether the file was rewritten (False: no Python shebang).
    """
    text = path.read_text(encoding="utf-8")
    first, _, body = text.partition("\n")
    if not (first.startswith("#!") and "python" in first):
        return False
    path.unlink()
    path.write_text(shebang(executable) + body, encoding="utf-8")
    os.chmod(path, 0o755)
    return True


def _with_interpreter(base: type[install_data], package_name: str) -> type[install_data]:
    class InstallDataWithInterpreter(base):  # type: ignore[misc,valid-type]
        """``base`` (install_data or colcon's symlink_data), then the ``lib/<pkg>/``
        executables get this interpreter's shebang."""

        def run(self) -> None:
            super().run()
            if self.dry_run:
                return
            for out in self.get_outputs():
                path = Path(out)
                if path.parent.parts[-2:] == ("lib", package_name) and path.is_file():
                    write_with_interpreter(path, sys.executable)

    InstallDataWithInterpreter.__name__ = base.__name__
    return InstallDataWithInterpreter


def lib_executables_cmdclass(package_name: str) -> dict[str, type[Command]]:
    """``cmdclass`` for setup(): install_data, and colcon's symlink_data when colcon runs setup.py."""
    classes: dict[str, type[Command]] = {"install_data": _with_interpreter(install_data, package_name)}
    try:
        from colcon_core.distutils.commands.symlink_data import symlink_data  # type: ignore[import-untyped]
    except ImportError:  # not built by colcon
        return classes
    classes["symlink_data"] = _with_interpreter(symlink_data, package_name)
    return classes
