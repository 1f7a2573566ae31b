"""The local contact model as a std_msgs/Float64MultiArray with a fixed, documented layout.

The pinned Jazzy wheels have no message for "a wrench, its derivative and the pose it was taken
at", and the project generates no .msg types, so the model travels as 38 float64 values in this
order (one dimension, label `LABEL`, size and stride `SIZE`; SI units, world frame):

    0      layout version (1)
    1      stamp [s]: the sender's clock when the model was handed over
    2      simulation time of the step [s]
    3      valid: 1 render it; 0 the step diverged, fade the force out
    4      resets: how many times the simulation was reset (a change restarts the renderer)
    5-7    tool position x0 the model was taken at [m]
    8-10   force on the tool f0 [N]
    11-13  torque on the tool about its origin t0 [N m]
    14-22  dF/dx [N/m], 3x3 row-major
    23-31  dT/dx [N], 3x3 row-major
    32-37  workspace bounds: lo xyz, hi xyz [m] (the scene's, for the renderer's pose checks)

The same vector is the payload of the simulation's shared-memory snapshot (gfem_ros.haptics).
"""

from __future__ import annotations

import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from ._arrays import as_float_array
from .errors import AdapterError

__all__ = ["LABEL", "SIZE", "local_model_from_msg", "local_model_from_vector", "local_model_msg", "local_model_vector"]

LABEL = "gfem_local_contact_model_v1"
SIZE = 38
VERSION = 1.0


def local_model_vector(position, force, torque, stiffness, torque_stiffness, time: float = 0.0, stamp: float = 0.0,
                       valid: bool = True, resets: int = 0, bounds=((-np.inf,) * 3, (np.inf,) * 3)) -> np.ndarray:
    """The 38 values of the layout above (float64)."""
    v = np.empty(SIZE)
    v[0], v[1], v[2], v[3], v[4] = VERSION, float(stamp), float(time), 1.0 if valid else 0.0, float(resets)
    v[5:8] = as_float_array(position, (3,), "position")
    v[8:11] = as_float_array(force, (3,), "force")
    v[11:14] = as_float_array(torque, (3,), "torque")
    v[14:23] = as_float_array(stiffness, (3, 3), "stiffness").reshape(9)
    v[23:32] = as_float_array(torque_stiffness, (3, 3), "torque_stiffness").reshape(9)
    lo, hi = bounds
    v[32:35] = as_float_array(lo, (3,), "bounds[0]")
    v[35:38] = as_float_array(hi, (3,), "bounds[1]")
    return v


def local_model_from_vector(v) -> dict:
    """The fields of a 38-value vector: position, force, torque, stiffness, torque_stiffness,
    time, stamp, valid, resets, bounds (arrays are copies)."""
    v = as_float_array(v, (SIZE,), "local model vector")
    if v[0] != VERSION:
        raise AdapterError(f"local model vector has layout version {v[0]!r}; this reader knows {VERSION:g}")
    return {
        "stamp": float(v[1]), "time": float(v[2]), "valid": bool(v[3] != 0.0), "resets": int(v[4]),
        "position": v[5:8].copy(), "force": v[8:11].copy(), "torque": v[11:14].copy(),
        "stiffness": v[14:23].reshape(3, 3).copy(), "torque_stiffness": v[23:32].reshape(3, 3).copy(),
        "bounds": (v[32:35].copy(), v[35:38].copy()),
    }


def local_model_msg(vector) -> Float64MultiArray:
    """A Float64MultiArray carrying a `local_model_vector`."""
    v = as_float_array(vector, (SIZE,), "local model vector")
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=LABEL, size=SIZE, stride=SIZE)]
    msg.data = v.tolist()
    return msg


def local_model_from_msg(msg: Float64MultiArray) -> dict:
    """The fields (see `local_model_from_vector`) of a Float64MultiArray in this layout; anything
    else (another label, size or version) raises AdapterError naming what differs."""
    dims = msg.layout.dim
    if len(dims) != 1 or dims[0].label != LABEL:
        labels = [d.label for d in dims]
        raise AdapterError(f"local model message has dimensions {labels}; expected one labelled {LABEL!r}")
    if dims[0].size != SIZE or len(msg.data) != SIZE or msg.layout.data_offset != 0:
        raise AdapterError(f"local model message has {len(msg.data)} values (size {dims[0].size}, offset "
                           f"{msg.layout.data_offset}); the layout has {SIZE} at offset 0")
    return local_model_from_vector(np.asarray(msg.data, dtype=np.float64))
