"""planner: mount kinematics, keyhole detection, trajectory reshaping and setpoint files.

The front module: the public API is imported from here. The command line (``plan-pass``) lives in
``planner.cli`` and only parses, calls one library function and writes.
"""

from .passlist import PassListRequest, list_passes

__all__ = ["PassListRequest", "list_passes"]
