"""``diagnostic_msgs`` conversion of the drivers' :class:`~finger_driver.driver_reports.Report` lists."""

from __future__ import annotations

from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from finger_driver.driver_reports import Report


def to_diagnostic_array(reports: list[Report], stamp: Any, hardware_id: str) -> DiagnosticArray:
    """Reports as a ``diagnostic_msgs/DiagnosticArray``."""
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    for report in reports:
        status = DiagnosticStatus()
        status.level = bytes((int(report.level),))
        status.name = report.name
        status.message = report.message
        status.hardware_id = hardware_id
        status.values = [KeyValue(key=k, value=v) for k, v in report.values]
        msg.status.append(status)
    return msg
