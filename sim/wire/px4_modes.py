"""PX4's mode numbers on the wire: ``custom_mode = main << 16 | sub << 24`` (px4_custom_mode.h).

The vehicle reports and the companion commands modes with these; both import them from here.
"""

from __future__ import annotations

PX4_MAIN_MANUAL = 1
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_SUB_AUTO_TAKEOFF = 2
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_LAND = 6
