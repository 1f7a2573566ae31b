"""Jaw angle adapters (sensor_msgs/JointState, CRTK's `jaw/measured_js`), object path both ways."""

from __future__ import annotations

import numpy as np
from sensor_msgs.msg import JointState

from ._arrays import stamp_parts, stamp_seconds, text
from .errors import AdapterError

__all__ = ["jaw_from_msg", "jaw_state_msg"]


def jaw_state_msg(angle: float, stamp=0.0, name: str = "jaw") -> JointState:
    """JointState of one joint `name` at `angle` [rad]; stamp in [s] or a Time."""
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp_parts(stamp)
    text(name, "name")
    msg.name = [name]
    msg.position = [float(angle)]
    return msg


def jaw_from_msg(msg: JointState) -> tuple[float, float]:
    """(jaw angle [rad], stamp [s]): position[0] (CRTK's jaw is the one joint of measured_js);
    AdapterError if there is none."""
    if len(msg.position) < 1:
        raise AdapterError("position: a jaw JointState needs position[0], the jaw angle [rad]")
    return float(np.float64(msg.position[0])), stamp_seconds(msg.header.stamp)
