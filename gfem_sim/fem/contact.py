"""Rigid tools in contact with the tissue, inside the implicit step.

Each node i that penetrates a tool feels a penalty energy E_i(phi_i), phi_i < 0 the signed
distance to the tool's surface, with stiffness k_i = kappa A_i (kappa [N/m^3]: pressure per metre
of penetration; A_i [m^2]: the node's share of the surface, so a uniform pressure is reproduced
whatever the mesh). E is quadratic, 1/2 k (phi + eps/2)^2 + k eps^2/24, beyond a smoothing depth
eps and cubic, -k phi^3 / (6 eps), within it, so it is twice continuously differentiable: the
stiffness ramps in over eps instead of switching on, which Newton's method (and a haptic device)
needs at the edge of the contact zone. Its gradient and Hessian enter f_int and K of the Newton
system like the elastic ones, so a stiff contact does not destabilise the step (it is implicit,
not an after-thought correction):

    f_i = -E'(phi) n_i                   (n = grad phi: it pushes the node out of the tool)
    K_i = E''(phi) n n^T + E'(phi) Hess(phi)   (E' <= 0, so the second term is negative
                                          semi-definite for a convex tool; dropped when
                                          projecting, which keeps K PSD)

Friction (a tool's `friction` mu > 0): regularised Coulomb friction as a lagged, smoothed
dissipation potential inside the implicit step (IPC, Li et al. 2020, sec. 5). Per node,

    D_i = mu lam_i f0(|u_i|),  u_i = P_i (x_i - a_i),  P_i = I - n_i n_i^T
    f0(y) = -y^3 / (3 e^2) + y^2 / e + e / 3 for y < e, y beyond;  f1 = f0' = 2 y / e - y^2 / e^2, 1
    f_i = -mu lam_i f1(|u|) u / |u|      (|f_i| <= mu lam_i: stick below, slide at mu lam_i)
    K_i = mu lam_i P (f1/y I + (f1' y - f1) / y^3 u u^T) P   (PSD: f0 is convex)

lam_i = -E'(phi) (the normal force) and n_i are lagged from the start of the step (the node's
start position against the tool's start pose), so D is a fixed convex potential within a step
and a line search on the incremental potential stays valid. a_i is the node's start position
carried by the tool's rigid motion over the step (p0, R0 -> p1, R1): a node stuck to a moving tool
moves with it. e = eps_v dt (`slip_velocity` eps_v [m/s]): slower relative motion sticks, so a
held load below mu lam creeps by less than eps_v per second. Newton starts with those nodes
moving with the tool (`predict_sticking`). Friction acts in the implicit solvers' steps only
(statics and the explicit solver are frictionless).

The wrench on the tool is minus the sum of the contact forces (normal and friction) on the nodes
(Newton's third law), with torque about the tool frame origin from the contact points
x_i - phi_i n_i on the surface.

Tools, in their own frame (pose: position p and rotation R, x_world = p + R x_tool):
  sphere   a ball of `radius` at the origin
  capsule  the segment (-half_length, 0, 0)..(half_length, 0, 0) thickened by `radius` (a probe,
           a striker edge)
  blade    the same segment with `radius` = half the blade's thickness; it also cuts (fracture.py)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import warp as wp

from gfem_sim.errors import GfemError
from gfem_sim.fem.elasticity import free_projection

__all__ = ["TOOL_SHAPES", "Tool", "ToolData", "contact_areas", "quaternion_to_matrix"]

TOOL_SHAPES = {"sphere": 0, "capsule": 1, "blade": 1}
_SPHERE = wp.constant(0)


@wp.struct
class ToolData:
    shape: int
    radius: wp.float64
    half_length: wp.float64
    stiffness: wp.float64
    smoothing: wp.float64
    position: wp.vec3d
    rotation: wp.mat33d
    friction: wp.float64
    slip_velocity: wp.float64
    start_position: wp.vec3d
    start_rotation: wp.mat33d


def quaternion_to_matrix(q) -> np.ndarray:
    """Rotation matrix of a unit quaternion (x, y, z, w) (ROS order)."""
    x, y, z, w = (float(v) for v in q)
    n = np.sqrt(x * x + y * y + z * z + w * w)
    if not np.isfinite(n) or n < 1e-12:
        raise GfemError(f"tool orientation quaternion {list(q)} is not a valid rotation")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


@dataclass
class Tool:
    """A rigid tool: shape, size [m], contact stiffness kappa [N/m^3], pose (world frame)."""

    shape: str = "sphere"
    radius: float = 0.005
    half_length: float = 0.0
    stiffness: float = 1.0e9
    smoothing: float = 1.0e-4
    """eps [m]: depth over which the contact stiffness ramps in (C2 penalty)."""
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    orientation: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    """Unit quaternion (x, y, z, w)."""
    friction: float = 0.0
    """Coulomb coefficient mu [-] between the tool and the tissue (0: frictionless)."""
    slip_velocity: float = 1.0e-3
    """eps_v [m/s]: relative tangential speed below which the contact sticks (the friction force
    ramps up over a slip of eps_v dt per step)."""

    def __post_init__(self):
        if self.shape not in TOOL_SHAPES:
            raise GfemError(f"tool.shape is {self.shape!r}; allowed: {', '.join(TOOL_SHAPES)}")
        for name in ("radius", "stiffness", "smoothing"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise GfemError(f"tool.{name} is {v}; it must be a finite number > 0")
        if not (np.isfinite(self.half_length) and self.half_length >= 0):
            raise GfemError(f"tool.half_length is {self.half_length}; it must be >= 0")
        if not (np.isfinite(self.friction) and self.friction >= 0):
            raise GfemError(f"tool.friction is {self.friction}; it must be a finite number >= 0")
        if not (np.isfinite(self.slip_velocity) and self.slip_velocity > 0):
            raise GfemError(f"tool.slip_velocity is {self.slip_velocity} m/s; it must be a finite number > 0")
        self.position = np.asarray(self.position, np.float64)
        self.orientation = np.asarray(self.orientation, np.float64)
        quaternion_to_matrix(self.orientation)  # validates

    @property
    def rotation(self) -> np.ndarray:
        return quaternion_to_matrix(self.orientation)

    def to_tool_frame(self, force, torque):
        """A wrench [N], [N m] given in the world frame (torque about the tool origin) expressed in
        the tool's own frame: R^T f, R^T t."""
        R = self.rotation
        return R.T @ np.asarray(force, float), R.T @ np.asarray(torque, float)

    def data(self, start: "Tool | None" = None) -> ToolData:
        """The kernels' view of this tool; `start`: the same tool at the start of the step (its
        pose is what friction carries the nodes from; None: not moving)."""
        start = self if start is None else start
        d = ToolData()
        d.shape = TOOL_SHAPES[self.shape]
        d.radius = float(self.radius)
        d.half_length = float(self.half_length) if self.shape != "sphere" else 0.0
        d.stiffness = float(self.stiffness)
        d.smoothing = float(self.smoothing)
        d.position = wp.vec3d(*self.position)
        d.rotation = wp.mat33d(*self.rotation.ravel())
        d.friction = float(self.friction)
        d.slip_velocity = float(self.slip_velocity)
        d.start_position = wp.vec3d(*start.position)
        d.start_rotation = wp.mat33d(*start.rotation.ravel())
        return d


def contact_areas(mesh) -> np.ndarray:
    """A_i [m^2]: a third of the area of the boundary triangles at each node; nodes inside the
    body (which a crack may expose) get V_i^(2/3) from their lumped volume instead."""
    X = mesh.vertices
    f = mesh.boundary_faces
    area = 0.5 * np.linalg.norm(np.cross(X[f[:, 1]] - X[f[:, 0]], X[f[:, 2]] - X[f[:, 0]]), axis=1)
    A = np.zeros(mesh.node_count)
    np.add.at(A, f.ravel(), np.repeat(area / 3.0, 3))
    V = np.zeros(mesh.node_count)
    np.add.at(V, mesh.tets.ravel(), np.repeat(mesh.volumes / 4.0, 4))
    interior = A == 0.0
    A[interior] = V[interior] ** (2.0 / 3.0)
    return A


@wp.func
def tool_distance_at(tool: ToolData, position: wp.vec3d, rotation: wp.mat33d, x: wp.vec3d):
    """`tool_distance` with the tool at the pose (position, rotation)."""
    local = wp.transpose(rotation) * (x - position)
    core = wp.vec3d()
    on_cylinder = int(0)
    if tool.shape != _SPHERE:
        t = wp.clamp(local[0], -tool.half_length, tool.half_length)
        core = wp.vec3d(t, wp.float64(0.0), wp.float64(0.0))
        if wp.abs(local[0]) < tool.half_length:
            on_cylinder = 1
    r = local - core
    dist = wp.length(r)
    n_local = wp.vec3d(wp.float64(0.0), wp.float64(0.0), wp.float64(1.0))
    if dist > wp.float64(1.0e-14):
        n_local = r / dist
    return dist - tool.radius, rotation * n_local, position + rotation * core, dist, on_cylinder


@wp.func
def tool_distance(tool: ToolData, x: wp.vec3d):
    """(phi, n, core, dist, on_cylinder): signed distance to the surface [m], outward unit normal,
    the closest point of the tool's core (centre or segment), the distance to it, and whether it
    lies inside a segment (cylindrical part: curvature only across the axis)."""
    phi, n, core, dist, on_cylinder = tool_distance_at(tool, tool.position, tool.rotation, x)
    return phi, n, core, dist, on_cylinder


@wp.func
def penalty(phi: wp.float64, k: wp.float64, eps: wp.float64):
    """(E, dE/dphi, d2E/dphi2) of the C2 penalty for phi < 0 (see the module docstring)."""
    if phi >= -eps:
        return -k * phi * phi * phi / (wp.float64(6.0) * eps), -k * phi * phi / (wp.float64(2.0) * eps), -k * phi / eps
    q = phi + wp.float64(0.5) * eps
    return wp.float64(0.5) * k * q * q + k * eps * eps / wp.float64(24.0), k * q, k


@wp.func
def friction_terms(tool: ToolData, x: wp.vec3d, x0: wp.vec3d, k: wp.float64, dt: wp.float64):
    """(D, grad D, Hess D, active) of one node's friction potential against `tool` (module
    docstring) at its end-of-step position x, from its start position x0; k = kappa A_i."""
    g = wp.vec3d()
    H = wp.mat33d()
    phi0, n0, core0, dist0, on_cylinder0 = tool_distance_at(tool, tool.start_position, tool.start_rotation, x0)
    if phi0 >= wp.float64(0.0):
        return wp.float64(0.0), g, H, 0
    e0, de0, dde0 = penalty(phi0, k, tool.smoothing)
    scale = -tool.friction * de0  # mu lam, lagged
    anchor = tool.position + tool.rotation * (wp.transpose(tool.start_rotation) * (x0 - tool.start_position))
    d = x - anchor
    u = d - wp.dot(n0, d) * n0
    y = wp.length(u)
    eps = tool.slip_velocity * dt
    Pt = wp.identity(3, dtype=wp.float64) - wp.outer(n0, n0)
    energy = scale * y
    if y < eps:
        energy = scale * (-y * y * y / (wp.float64(3.0) * eps * eps) + y * y / eps + eps / wp.float64(3.0))
        f1_y = (wp.float64(2.0) * eps - y) / (eps * eps)  # f1(y) / y
        g = (scale * f1_y) * u
        H = (scale * f1_y) * Pt
        if y > wp.float64(0.0):  # (f1' y - f1) / y^3 = -1 / (e^2 y); u u^T / y stays finite as y -> 0
            H = H - (scale / (eps * eps * y)) * wp.outer(u, u)
    else:
        g = (scale / y) * u
        H = (scale / y) * (Pt - wp.outer(u, u) / (y * y))
    return energy, g, H, 1


@wp.kernel
def accumulate_contact(
    x: wp.array(dtype=wp.vec3d),
    w: wp.array(dtype=wp.vec3d),
    area: wp.array(dtype=wp.float64),
    fixed: wp.array(dtype=wp.int32),
    diag_index: wp.array(dtype=wp.int32),
    tools: wp.array(dtype=ToolData),
    tool_count: int,
    project: int,
    hessian_scale: wp.float64,
    energy: wp.array(dtype=wp.float64),
    f_int: wp.array(dtype=wp.vec3d),
    kw: wp.array(dtype=wp.vec3d),
    blocks: wp.array(dtype=wp.mat33d),
):
    """Penalty contact of every node not fully held with every tool: energy, gradient into f_int,
    K w into kw and hessian_scale * P K P into the node's diagonal block (an empty `blocks` skips
    it; P removes the node's Dirichlet components)."""
    i = wp.tid()
    if fixed[i] == 7:
        return
    P = free_projection(fixed[i])
    for k in range(tool_count):
        tool = tools[k]
        phi, n, core, dist, on_cylinder = tool_distance(tool, x[i])
        if phi < wp.float64(0.0):
            e, de, dde = penalty(phi, tool.stiffness * area[i], tool.smoothing)
            wp.atomic_add(energy, 0, e)
            wp.atomic_add(f_int, i, de * n)
            K = dde * wp.outer(n, n)
            if project == 0 and dist > wp.float64(1.0e-14):
                # E' Hess(phi): Hess(|r|) = (I - n n^T) / |r| (minus the axis direction on a cylinder)
                Pt = wp.identity(3, dtype=wp.float64) - wp.outer(n, n)
                if on_cylinder != 0:
                    axis = tool.rotation[:, 0]
                    Pt = Pt - wp.outer(axis, axis)
                K = K + (de / dist) * Pt
            wp.atomic_add(kw, i, K * w[i])
            if blocks.shape[0] > 0:
                wp.atomic_add(blocks, diag_index[i], hessian_scale * (P * K * P))


@wp.kernel
def accumulate_friction(
    x: wp.array(dtype=wp.vec3d),
    x_start: wp.array(dtype=wp.vec3d),
    area: wp.array(dtype=wp.float64),
    fixed: wp.array(dtype=wp.int32),
    diag_index: wp.array(dtype=wp.int32),
    tools: wp.array(dtype=ToolData),
    tool_count: int,
    dt: wp.float64,
    hessian_scale: wp.float64,
    energy: wp.array(dtype=wp.float64),
    f_int: wp.array(dtype=wp.vec3d),
    blocks: wp.array(dtype=wp.mat33d),
):
    """Friction of every node not fully held with every tool of friction > 0, over a step of dt
    [s] from x_start: potential into energy, gradient into f_int, hessian_scale * P K P into the
    node's diagonal block (an empty `blocks` skips it)."""
    i = wp.tid()
    if fixed[i] == 7:
        return
    P = free_projection(fixed[i])
    for k in range(tool_count):
        tool = tools[k]
        if tool.friction > wp.float64(0.0):
            e, g, H, active = friction_terms(tool, x[i], x_start[i], tool.stiffness * area[i], dt)
            if active != 0:
                wp.atomic_add(energy, 0, e)
                wp.atomic_add(f_int, i, g)
                if blocks.shape[0] > 0:
                    wp.atomic_add(blocks, diag_index[i], hessian_scale * (P * H * P))


@wp.kernel
def predict_sticking(
    x_start: wp.array(dtype=wp.vec3d),
    area: wp.array(dtype=wp.float64),
    fixed: wp.array(dtype=wp.int32),
    tools: wp.array(dtype=ToolData),
    tool_count: int,
    dt: wp.float64,
    v_k: wp.array(dtype=wp.vec3d),
):
    """Newton's first iterate: nodes in contact with a tool of friction > 0 at the start of the
    step move with it tangentially (the tool's rigid motion of their start position over dt).
    Started from the previous velocity instead, a node at rest under a tool that starts moving
    begins on the flat, sliding side of f1 and Newton needs tens of iterations (measured 89)."""
    i = wp.tid()
    if fixed[i] == 7:
        return
    P = free_projection(fixed[i])
    for k in range(tool_count):
        tool = tools[k]
        if tool.friction > wp.float64(0.0):
            x0 = x_start[i]
            phi0, n0, core0, dist0, on_cylinder0 = tool_distance_at(tool, tool.start_position, tool.start_rotation, x0)
            if phi0 < wp.float64(0.0):
                anchor = tool.position + tool.rotation * (wp.transpose(tool.start_rotation) * (x0 - tool.start_position))
                Pt = wp.identity(3, dtype=wp.float64) - wp.outer(n0, n0)
                v_k[i] = v_k[i] + P * (Pt * ((anchor - x0) / dt - v_k[i]))


@wp.kernel
def contact_wrench(
    x: wp.array(dtype=wp.vec3d),
    area: wp.array(dtype=wp.float64),
    fixed: wp.array(dtype=wp.int32),
    tools: wp.array(dtype=ToolData),
    tool_count: int,
    force: wp.array(dtype=wp.vec3d),
    torque: wp.array(dtype=wp.vec3d),
    node_force: wp.array(dtype=wp.vec3d),
):
    """Wrench on each tool [N, N m] (world frame, torque about the tool origin): minus the sum of
    the contact forces on the nodes, applied at their contact points. node_force: the contact
    force on each node (from all tools) [N]."""
    i = wp.tid()
    total = wp.vec3d()
    if fixed[i] != 7:
        for k in range(tool_count):
            tool = tools[k]
            phi, n, core, dist, on_cylinder = tool_distance(tool, x[i])
            if phi < wp.float64(0.0):
                e, de, dde = penalty(phi, tool.stiffness * area[i], tool.smoothing)
                f_node = -de * n
                total = total + f_node
                contact_point = x[i] - phi * n
                wp.atomic_add(force, k, -f_node)
                wp.atomic_add(torque, k, wp.cross(contact_point - tool.position, -f_node))
    node_force[i] = total


@wp.kernel
def friction_wrench(
    x: wp.array(dtype=wp.vec3d),
    x_start: wp.array(dtype=wp.vec3d),
    area: wp.array(dtype=wp.float64),
    fixed: wp.array(dtype=wp.int32),
    tools: wp.array(dtype=ToolData),
    tool_count: int,
    dt: wp.float64,
    force: wp.array(dtype=wp.vec3d),
    torque: wp.array(dtype=wp.vec3d),
    node_force: wp.array(dtype=wp.vec3d),
):
    """Adds the friction of the step of dt [s] from x_start to `contact_wrench`'s outputs: minus
    the friction forces on the nodes, applied at their closest points on the tool surface."""
    i = wp.tid()
    if fixed[i] == 7:
        return
    for k in range(tool_count):
        tool = tools[k]
        if tool.friction > wp.float64(0.0):
            e, g, H, active = friction_terms(tool, x[i], x_start[i], tool.stiffness * area[i], dt)
            if active != 0:
                phi, n, core, dist, on_cylinder = tool_distance(tool, x[i])
                contact_point = x[i] - phi * n
                wp.atomic_add(force, k, g)
                wp.atomic_add(torque, k, wp.cross(contact_point - tool.position, g))
                node_force[i] = node_force[i] - g


@wp.kernel
def contact_node_stiffness(
    x: wp.array(dtype=wp.vec3d),
    area: wp.array(dtype=wp.float64),
    fixed: wp.array(dtype=wp.int32),
    tools: wp.array(dtype=ToolData),
    tool: int,
    stiffness: wp.array(dtype=wp.mat33d),
    contact_point: wp.array(dtype=wp.vec3d),
):
    """Per node, d(contact force on the node)/d(tool translation) = E''(phi) n n^T [N/m] for one
    tool (zero where the node is not in contact), and its contact point on the tool surface."""
    i = wp.tid()
    K = wp.mat33d()
    c = x[i]
    if fixed[i] != 7:
        phi, n, core, dist, on_cylinder = tool_distance(tools[tool], x[i])
        if phi < wp.float64(0.0):
            e, de, dde = penalty(phi, tools[tool].stiffness * area[i], tools[tool].smoothing)
            K = dde * wp.outer(n, n)
            c = x[i] - phi * n
    stiffness[i] = K
    contact_point[i] = c


@wp.kernel
def friction_node_stiffness(
    x: wp.array(dtype=wp.vec3d),
    x_start: wp.array(dtype=wp.vec3d),
    area: wp.array(dtype=wp.float64),
    fixed: wp.array(dtype=wp.int32),
    tools: wp.array(dtype=ToolData),
    tool: int,
    dt: wp.float64,
    stiffness: wp.array(dtype=wp.mat33d),
    contact_point: wp.array(dtype=wp.vec3d),
):
    """Adds friction's d(force on the node)/d(tool translation) to `contact_node_stiffness`'s: the
    friction Hessian (the force depends on x - a, and a moves with the tool), large while the
    node sticks (2 mu lam / (eps_v dt) tangentially), mu lam / |u| across the slip when sliding."""
    i = wp.tid()
    if fixed[i] == 7 or tools[tool].friction <= wp.float64(0.0):
        return
    e, g, H, active = friction_terms(tools[tool], x[i], x_start[i], tools[tool].stiffness * area[i], dt)
    if active != 0:
        phi, n, core, dist, on_cylinder = tool_distance(tools[tool], x[i])
        stiffness[i] = stiffness[i] + H
        contact_point[i] = x[i] - phi * n
