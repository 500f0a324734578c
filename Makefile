# Two commands for a fresh machine with python3 and pip:
#   make run    the main job (the stack on the simulator)
#   make test   ruff, mypy and every test
# Both create .venv when it is missing and install the pinned dependencies.

# The interpreter .venv is made from: the system's CPython 3.11 when it can make a venv, else
# python3 on PATH (PYTHON=... overrides; an existing .venv is kept: `make clean` to remake it).
# Measured here: pyenv's 3.11.7 (libpython shared, Debian's linked in: the likely reason) costs
# the stack 15-20 % more CPU at 1 kHz and update() 10-25 % more than Debian's (README *Installing*).
SYSTEM_PYTHON := /usr/bin/python3.11
PYTHON ?= $(shell $(SYSTEM_PYTHON) -c 'import venv, ensurepip' >/dev/null 2>&1 && echo $(SYSTEM_PYTHON) || echo python3)
VENV ?= .venv
PY := $(VENV)/bin/python
DEPS_STAMP := $(VENV)/.deps-installed
PKGS := src/finger_control src/finger_driver src/finger_sim
PKG_SOURCES := $(shell find src config -type f -not -path '*/__pycache__/*' -not -name '*.pyc' 2>/dev/null)
PKGS_STAMP := $(VENV)/.pkgs-installed

export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

.PHONY: run test lint install clean bench colcon-build

$(DEPS_STAMP): requirements.txt constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt -c constraints.txt
	touch $@

# A plain (non-editable) install, so that the ament index marker, package.xml,
# config files and lib/<pkg>/ executables land in the venv for the ROS tools.
$(PKGS_STAMP): $(DEPS_STAMP) $(PKG_SOURCES)
	rm -rf $(addsuffix /build,$(PKGS))
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation --force-reinstall $(PKGS)
	rm -rf $(addsuffix /build,$(PKGS))
	touch $@

install: $(PKGS_STAMP)

run: install
	$(VENV)/bin/finger-stiffness-table
	$(VENV)/bin/finger-stack

lint: install
	$(PY) -m ruff check src test bench
	$(PY) -m mypy

test: lint
	$(PY) -m pytest

bench: install
	for b in bench/bench_*.py; do $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) build install log
