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
from gfem_sim.errors import GfemError
from gfem_sim.fem.material import MATERIAL_PRESETS
from gfem_sim.linalg.multigrid import PRESETS
from gfem_sim.instruments import check_instrument_name, Instrument, INSTRUMENT_SHAPES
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
    Spec("newton_iterations", 0, "Newton iterations per step, at most (0 = the scene's; preset accurate: 10)", (0, 50),
         read_only=True),
    Spec("newton_tol", 0.0, "Newton stops at max |dv| dt <= this x the body's size (0 = the scene's; accurate: 1e-5)",
         (0.0, 0.1), read_only=True),
    Spec("solver_preset", "", "multigrid preset: accurate, paper, vcycle or pcg ('' = the scene's)", read_only=True,
         choices=("", *PRESETS)),
    Spec("tolerance", 0.0, "multigrid: CG preconditioned by the V-cycle to this relative residual (0 = the preset's)",
         (0.0, 0.5), read_only=True),
    Spec("contact_smoothing", 0.5, "contact stiffness ramps in over this many element sizes", (0.01, 5.0), read_only=True),
    Spec("rate_hz", 100.0, "simulation steps per second; dt = 1 / rate_hz (real time)", (1.0, 2000.0)),
    Spec("catch_up_steps", 0, "after a slow step, late steps run at once while the simulation is at most this many "
         "steps behind (simulated time stays wall time; it takes CPU time the haptic renderer may need); further "
         "behind it restarts its schedule (0: always)", (0, 1000), read_only=True),
    Spec("haptic_rate_hz", 1000.0, "tool/contact_wrench rate, from the local contact model", (10.0, 5000.0)),
    Spec("mesh_publish_hz", 30.0, "surface_points rate (0: off)", (0.0, 240.0)),
    Spec("marker_hz", 5.0, "surface_marker rate for RViz (0: off)", (0.0, 60.0)),
    Spec("world_frame", "world", "frame_id of the scene: poses, cut lines and the surface are in it"),
    Spec("instruments", ["tool"], "instrument names; each has its own <name>_* parameters and topics "
         "<name>/measured_cp, <name>/contact_wrench (and <name>/jaw/measured_js for a grasper)", read_only=True),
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
    Spec("haptic_renderer", "process", "where each instrument's <name>/contact_wrench is rendered: process (a child "
         "process per instrument, with its own interpreter and ROS context), thread (a thread of the node per "
         "instrument), remote (none here: gfem_haptics beside the device renders <name>/local_model)", read_only=True, choices=("process", "thread", "remote")),
    Spec("haptic_priority", "normal", "scheduling of the renderer process: normal, nice (-10) or fifo (SCHED_FIFO; "
         "both need CAP_SYS_NICE or an rtprio/nice limit, else it runs at normal priority and says so)", read_only=True,
         choices=("normal", "nice", "fifo")),
]


def instrument_specs(name: str) -> list[Spec]:
    """The parameters of instrument `name` (for the default instrument "tool": tool_shape, ...)."""
    return [
        Spec(f"{name}_frame", name, f"frame_id of {name}'s wrench (it is expressed in the instrument's frame)"),
        Spec(f"{name}_shape", "sphere", f"{name}'s shape (grasper: two capsule jaws hinged at its origin)", read_only=True,
             choices=INSTRUMENT_SHAPES),
        Spec(f"{name}_radius", 0.005, f"{name}'s radius [m] (capsule, blade, grasper jaws: of the segment)", (1e-4, 0.1),
             read_only=True),
        Spec(f"{name}_friction", -1.0, f"Coulomb mu between {name} and the tissue (-1: the scene material's)", (-1.0, 10.0),
             read_only=True),
        Spec(f"{name}_jaw_length", 0.02, f"grasper {name}: length of each jaw from the hinge [m]", (1e-3, 0.2), read_only=True),
        Spec(f"{name}_max_jaw_angle", 1.0, f"grasper {name}: widest jaw angle [rad] (0: closed; jaw angles beyond are refused)",
             (0.01, 3.0), read_only=True),
    ]


_TOOL_AT = [s.name for s in SPECS].index("max_force")
SPECS[_TOOL_AT:_TOOL_AT] = instrument_specs("tool")  # where tool_frame, tool_shape and tool_radius always were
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


def check(name: str, value, spec: Spec | None = None) -> str | None:
    """Why `value` is not acceptable for parameter `name` (None: it is); `spec`: its Spec, for
    those not in SPECS (another instrument's)."""
    spec = BY_NAME.get(name) if spec is None else spec
    if spec is None:
        return None
    if name == "instruments":
        return check_instrument_names(value)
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


def check_instrument_names(names) -> str | None:
    """Why `names` is not an acceptable `instruments` list (None: it is)."""
    names = list(names)
    if not names:
        return "instruments must name at least one instrument"
    if len(set(names)) != len(names):
        return f"instruments {names}: each name once"
    for n in names:
        try:
            check_instrument_name(n)
        except GfemError as e:
            return f"instruments: {e}"
        clash = [s.name for s in instrument_specs(n) if s.name in BY_NAME and n != "tool"]
        if clash:  # e.g. "pose": its pose_frame would be the node's own
            return f"instruments: instrument name {n!r} would give it the node's own parameter {clash[0]}; choose another name"
    return None


def instrument_parameters(params: dict, name: str) -> dict:
    """`name`'s parameters from `params`, defaults where missing (sessions recorded before
    instruments existed hold only tool_shape and tool_radius)."""
    return {s.name[len(name) + 1:]: params.get(s.name, s.default) for s in instrument_specs(name)}


def instruments(params: dict, scene) -> list[Instrument]:
    """The node's instruments, parked above the middle of the scene's top face (out of contact)."""
    names = list(params.get("instruments", ["tool"]))
    reason = check_instrument_names(names)
    if reason:
        raise GfemError(f"parameter {reason}")
    out = []
    for name in names:
        p = instrument_parameters(params, name)
        for spec in instrument_specs(name):
            reason = check(spec.name, params.get(spec.name, spec.default), spec)
            if reason:
                raise GfemError(f"parameter {reason}")
        grasper = p["shape"] == "grasper"
        tool = device_tool(scene, "capsule" if grasper else p["shape"], p["radius"], params["contact_smoothing"])
        if p["friction"] >= 0.0:
            tool = replace(tool, friction=float(p["friction"]))
        if grasper:  # the hinge high enough that the open jaws clear the surface
            lift = p["jaw_length"] * np.sin(0.5 * p["max_jaw_angle"])
            tool = replace(tool, position=tool.position + np.array([0.0, 0.0, lift]))
        out.append(Instrument(name, p["shape"], tool, jaw_length=p["jaw_length"], max_jaw_angle=p["max_jaw_angle"]))
    return out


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
        scene, device, instruments=instruments(p, scene),
        solver_overrides={"grid": p["grid"] or None, "newton_iterations": p["newton_iterations"] or None,
                          "newton_tol": p.get("newton_tol") or None,
                          "preset": p.get("solver_preset") or None, "tolerance": p.get("tolerance") or None},
        cut_direction=p["cut_direction"], cut_depth=p["cut_depth"], stiffness_every=p["stiffness_every"],
        dt=1.0 / p["rate_hz"], anchor_stiffness=p.get("anchor_stiffness", 100.0),
        brush_reach=p.get("brush_reach") or None,
    )
