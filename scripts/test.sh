#!/usr/bin/env bash
# Set up everything the tests need on a bare Debian machine, then run them.
# Debian packages: Hamlib's rotctld (the real peer for the rotator-driver tests) and socat
# (pseudo-terminal pairs for the serial tests). Python packages: the project with its test extras.
set -euo pipefail
cd "$(dirname "$0")/.."
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
if ! command -v rotctld >/dev/null 2>&1 || ! command -v socat >/dev/null 2>&1; then
  $SUDO apt-get update -qq
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libhamlib-utils socat
fi
python3 -m pip install -q -e '.[test]'
python3 -m pytest -q "$@"
