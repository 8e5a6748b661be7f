"""End-effector control: serial protocol, link, simulated firmware, GPS and the sample log.

Importing this package registers the ``sim://`` URL handler with pyserial, so
``serial.serial_for_url("sim://?faults=default&seed=1")`` opens a simulated end
effector and ``serial.serial_for_url("sim://gps")`` a simulated GPS receiver.
"""

from __future__ import annotations

import serial

if "leafkit.device" not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append("leafkit.device")

from leafkit.device.firmware_sim import FirmwareConfig, steps_per_hole  # noqa: E402
from leafkit.device.link import EndEffector, Status  # noqa: E402

__all__ = ["EndEffector", "FirmwareConfig", "Status", "steps_per_hole"]
