"""Start and stop Hamlib's rotctld for tests: free loopback ports, stopped by PID.

A missing Hamlib is a failure, not a skip: ./scripts/test.sh installs libhamlib-utils."""

from __future__ import annotations

import shutil
import socket
import subprocess
import time

import pytest


def require(tool: str) -> str:
    path = shutil.which(tool)
    if path is None:
        pytest.fail(f"{tool} is not installed: run ./scripts/test.sh (it installs Debian libhamlib-utils)")
    return path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Rotctld:
    def __init__(self, model: int, device: str | None = None):
        self.port = free_port()
        args = [require("rotctld"), "-m", str(model), "-T", "127.0.0.1", "-t", str(self.port)]
        if device:
            args += ["-r", device]
        self.proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.2):
                    return
            except OSError:
                if self.proc.poll() is not None:
                    raise RuntimeError(f"rotctld exited: {self.proc.stderr.read().decode(errors='replace')}")
                time.sleep(0.05)
        self.stop()
        raise RuntimeError(f"rotctld -m {model} did not listen on 127.0.0.1:{self.port}")

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
