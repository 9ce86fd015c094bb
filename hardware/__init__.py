"""hardware: what a plan meets in the real world.

Rotator drivers behind one URL scheme (``hardware.drivers.open_rotator``: rotctld://, gs232b://,
easycomm2://, rot2prog://, sim://), their transports and the simulator with its emulated
controllers (``hardware.simulator``), the live run (``hardware.session.TrackSession``, a state
machine of checks, pre-position, arrival, tracking and finish; ``hardware.live`` is its front and
``track-pass`` its command), the rotctld-compatible proxy for Gpredict and SatNOGS
(``hardware.proxy`` on ``hardware.rotctl_protocol`` and ``hardware.identify``; ``track-pass
--serve``), the link budget and pointing loss (``hardware.link``), received-power sources and the
estimators that close the loop on them (``hardware.signal_source``: sim://, udp://, file://;
``hardware.estimate``: the unscented Kalman filter and step-track; ``hardware.closed_loop``: the
loop in the live run, ``track-pass --signal``), and torque and
wind sizing (``hardware.sizing``). This front module names the link and sizing API; the drivers
and the live run are used through their modules and the ``track-pass`` command.
"""

_KEYHOLE_PLANNER = True     # this is keyhole-planner's hardware (planner._ours.check_ours)

import logging as _logging

# the package's logger ("hardware"; its modules log under it, as "hardware.<module>"): silent unless the
# program using the package configures logging; the commands' -v/-q set it (planner.cliargs.start_logging)
_logging.getLogger(__name__).addHandler(_logging.NullHandler())

from .link import LINK_PRESETS, Link, link_along, parabolic_gain_db, pointing_loss_db, received_power_dbw
from .sizing import gravity_torque_nm, inertial_torque_nm, max_wind_m_s, wind_force_n, wind_torque_nm

__all__ = ["LINK_PRESETS", "Link", "link_along", "parabolic_gain_db", "pointing_loss_db", "received_power_dbw",
           "gravity_torque_nm", "inertial_torque_nm", "max_wind_m_s", "wind_force_n", "wind_torque_nm"]
