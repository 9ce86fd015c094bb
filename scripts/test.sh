#!/usr/bin/env bash
# Set up everything the tests need on a bare Debian machine, then run them.
# Debian packages: libhamlib-utils (rotctld and rotctl, the real peers of the rotator-driver tests;
# the serial tests make their pseudo-terminal pairs with os.openpty); g++ and the Python headers,
# for the compiled loops (planner/_loops.cpp, setup.py), when missing. Python packages: the
# project with its test extras (pytest, pytest-timeout, hypothesis, Skyfield as an oracle, Dask, mypy,
# ruff, pytest-xdist). ruff checks the whole tree (pyflakes and import order, [tool.ruff]), mypy the public API
# ([tool.mypy]), both configured in pyproject.toml; then the tests run (markers and the per-test
# timeout: [tool.pytest.ini_options]).
set -euo pipefail
cd "$(dirname "$0")/.."
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
NEED=""
if ! command -v rotctld >/dev/null 2>&1 || ! command -v rotctl >/dev/null 2>&1; then NEED="libhamlib-utils"; fi
if ! command -v g++ >/dev/null 2>&1; then NEED="$NEED g++"; fi
if ! python3 -c 'import os, sysconfig; raise SystemExit(not os.path.exists(sysconfig.get_paths()["include"] + "/Python.h"))'; then
  NEED="$NEED python3-dev"
fi
if [ -n "$NEED" ]; then
  $SUDO apt-get update -qq
  # shellcheck disable=SC2086
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $NEED
fi
python3 -m pip install -q -e '.[test]'
python3 -m ruff check .
python3 -m mypy
NO_MKDOCS_2_WARNING=1 python3 -m mkdocs build --strict -d "$(mktemp -d)"   # the docs site (mkdocs.yml), outside the tree
# Three pytest-xdist workers on the two cores (--dist loadgroup, tests/conftest.py): the realtime tests
# as one group on one worker, in order (mostly waiting on peers and sleeps), the rehearsal against
# rotctld -m 1 at 1x (about 140 s of real time, mostly waiting) as its own group, and the tests that
# only compute (the proxy's whole-pass rehearsals on a lockstep clock among them) on whichever worker is
# free, so both cores compute while the waiting goes on. Arguments go to pytest (test paths, -k, -m,
# -n 0 for one process).
python3 -m pytest -q -n 3 --dist loadgroup "$@"
