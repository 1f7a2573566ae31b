"""gfem_node's parameters: one table of names, defaults, ranges and meaning.

rclpy enforces the types, the numeric ranges and read-only flags of the descriptors below (at
start-up from `--params-file`/`-p`, and on `ros2 param set`); `check` adds what a descriptor cannot
say (choices, 3-vectors), so a bad change is refused with a reason naming the parameter.
Read-only parameters shape the model (scene, mesh, device, tool): changing them needs a restart.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

import gfem_sim
from gfem_sim.fem.contact import TOOL_SHAPES
from gfem_sim.fem.material import MATERIAL_PRESETS
from gfem_sim.simulation import device_tool, Simulation


@dataclass(frozen=True)
class Spec:
    name: str
    default: object
    description: str
    range: tuple | None = None
    read_only: bool = False
    choices: tuple | None = None
    dynamic: bool = False
    """Accept any type (e.g. resolution: "35k" or 35000)."""


SPECS = [
    Spec("scene", "block", "built-in scene name or path of a scene YAML", read_only=True),
    Spec("resolution", "5k", "mesh size: 5k, 35k, 160k or a tet count", read_only=True, dynamic=True),
    Spec("device", "cpu", "Warp device: cpu, cuda or cuda:N (cuda falls back to cpu with a warning)", read_only=True),
    Spec("grid", "", "multigrid grid setup, coarse to fine, e.g. 50/1000/all ('' = the scene's)", read_only=True),
    Spec("newton_iterations", 2, "Newton iterations per step (each one multigrid solve)", (1, 20), read_only=True),
    Spec("solver_preset", "", "multigrid preset: paper, vcycle or pcg ('' = the scene's)", read_only=True,
         choices=("", "paper", "vcycle", "pcg")),
    Spec("tolerance", 0.0, "multigrid: CG preconditioned by the V-cycle to this relative residual (0 = the preset's)",
         (0.0, 0.5), read_only=True),
    Spec("contact_smoothing", 0.5, "contact stiffness ramps in over this many element sizes", (0.01, 5.0), read_only=True),
    Spec("rate_hz", 100.0, "simulation steps per second; dt = 1 / rate_hz (real time)", (1.0, 2000.0)),
    Spec("haptic_rate_hz", 1000.0, "tool/contact_wrench rate, from the local contact model", (10.0, 5000.0)),
    Spec("mesh_publish_hz", 30.0, "surface_points rate (0: off)", (0.0, 240.0)),
    Spec("marker_hz", 5.0, "surface_marker rate for RViz (0: off)", (0.0, 60.0)),
    Spec("world_frame", "world", "frame_id of the scene: poses, cut lines and the surface are in it"),
    Spec("tool_frame", "tool", "frame_id of the wrench (it is expressed in the tool's frame)"),
    Spec("tool_shape", "sphere", "rigid tool of the device", read_only=True, choices=tuple(TOOL_SHAPES)),
    Spec("tool_radius", 0.005, "tool radius [m]", (1e-4, 0.1), read_only=True),
    Spec("max_force", 10.0, "the wrench's force is capped at this [N] (the device's limit)", (0.0, 100.0)),
    Spec("force_scale", 1.0, "force sent to the device = force_scale * contact force", (0.0, 100.0)),
    Spec("pose_scale", 1.0, "scene position = pose_scale * device position + pose_offset", (0.01, 100.0)),
    Spec("pose_offset", [0.0, 0.0, 0.0], "[m], see pose_scale"),
    Spec("pose_frame", "world", "frame_id device poses must carry ('' in a message: unset, accepted)"),
    Spec("workspace_margin", 0.1, "poses farther than this outside the scene's bounds are refused [m]", (0.0, 10.0)),
    Spec("max_pose_jump", 0.02, "a pose farther than this from the last one is a glitch, refused [m]", (1e-4, 1.0)),
    Spec("max_stamp_lead", 0.5, "poses stamped further ahead of the node's clock are refused [s]", (0.0, 60.0)),
    Spec("max_stamp_age", 1.0, "poses stamped further behind the node's clock are refused and counted [s] (0: off)",
         (0.0, 3600.0)),
    Spec("cut_direction", [0.0, 0.0, -1.0], "a cut_line is swept along this direction (world frame)"),
    Spec("cut_depth", 0.02, "... over this depth [m]", (1e-4, 1.0)),
    Spec("record", "", "record the session to this MCAP path ('' = off); finished on SIGINT/SIGTERM", read_only=True),
    Spec("record_layout", "file", "file: one .mcap; rosbag2: a folder with metadata.yaml, as ros2 bag writes",
         read_only=True, choices=("file", "rosbag2")),
    Spec("record_split_s", 0.0, "rosbag2 layout: finish the .mcap piece and start the next every this many seconds "
         "(0: one file); after a crash only the last piece needs `gfem recover`", (0.0, 86400.0), read_only=True),
    Spec("stiffness_every", 1, "refresh the contact stiffness every k steps (the force every step)", (1, 1000)),
    Spec("material", "", "named material replacing the scene's ('' = the scene's; ductile: clay-like, dents stay)",
         read_only=True, choices=("", *MATERIAL_PRESETS)),
    Spec("tool_mode", "contact", "contact: the tool pushes; brush: it also grabs the surface it touches and drags it",
         choices=("contact", "brush")),
    Spec("brush_reach", 0.0, "the brush grabs nodes this far beyond the tool's surface [m] (0: the tool radius)",
         (0.0, 0.1), read_only=True),
    Spec("anchor_stiffness", 100.0, "anchor and brush springs: k = this x E x element size [N/m]", (1.0, 1.0e4), read_only=True),
    Spec("export_dir", "exports", "~/save writes the tet mesh (.vtu) and the surface (.obj) into this folder"),
    Spec("haptic_renderer", "process", "where tool/contact_wrench is rendered: process (a child process with its own "
         "interpreter and ROS context), thread (a thread of the node), remote (none here: gfem_haptics beside the "
         "device renders tool/local_model)", read_only=True, choices=("process", "thread", "remote")),
    Spec("haptic_priority", "normal", "scheduling of the renderer process: normal, nice (-10) or fifo (SCHED_FIFO; "
         "both need CAP_SYS_NICE or an rtprio/nice limit, else it runs at normal priority and says so)", read_only=True,
         choices=("normal", "nice", "fifo")),
]
BY_NAME = {s.name: s for s in SPECS}


def descriptor(spec: Spec) -> ParameterDescriptor:
    d = ParameterDescriptor(description=spec.description, read_only=spec.read_only, dynamic_typing=spec.dynamic)
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    if spec.range is not None:
        lo, hi = spec.range
        if isinstance(spec.default, int):
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    return d


def check(name: str, value) -> str | None:
    """Why `value` is not acceptable for parameter `name` (None: it is)."""
    spec = BY_NAME.get(name)
    if spec is None:
        return None
    if spec.choices and value not in spec.choices:
        return f"{name} is {value!r}; allowed: {', '.join(spec.choices)}"
    if name in ("pose_offset", "cut_direction"):
        v = np.asarray(list(value), float)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            return f"{name} must be 3 finite numbers, got {list(value)}"
        if name == "cut_direction" and not np.linalg.norm(v) > 0.0:
            return "cut_direction must not be zero"
    if (name.endswith("_frame") or name == "export_dir") and not str(value).strip():
        return f"{name} must not be empty"
    return None


def simulation(params: dict, device):
    """The `gfem_sim.simulation.Simulation` these node parameters describe, on `device` (the node
    and `gfem replay` build the same one). dt = 1 / rate_hz: each step advances the wall time it
    is given."""
    p = params
    resolution = int(p["resolution"]) if str(p["resolution"]).isdigit() else str(p["resolution"])
    scene = gfem_sim.load_scene(p["scene"], resolution=resolution)
    if p.get("material"):  # sessions recorded before this parameter existed have none

        scene = replace(scene, material=MATERIAL_PRESETS[p["material"]])
    return Simulation(
        scene, device, tool=device_tool(scene, p["tool_shape"], p["tool_radius"], p["contact_smoothing"]),
        solver_overrides={"grid": p["grid"] or None, "newton_iterations": p["newton_iterations"],
                          "preset": p.get("solver_preset") or None, "tolerance": p.get("tolerance") or None},
        cut_direction=p["cut_direction"], cut_depth=p["cut_depth"], stiffness_every=p["stiffness_every"],
        dt=1.0 / p["rate_hz"], anchor_stiffness=p.get("anchor_stiffness", 100.0),
        brush_reach=p.get("brush_reach") or None,
    )
