"""The Newton physics engine's VBD soft-body solver (PyPI `newton`, built on the same Warp) as a
peer behind our solver interface:

    stepper = NewtonVBDStepper(model, iterations=10)
    stepper.step(state_0, state_1, control, dt)      # our State objects in and out

What is matched (`NewtonVBDStepper.mismatch` lists what is not):
  mesh      the same nodes and tets (newton.ModelBuilder.add_soft_mesh, positions as given);
  material  VBD's tets are always stable Neo-Hookean (Smith et al. 2018, no log barrier), with
            lambda_NH = lambda + mu from the Lame pair it is given: our "neohookean" energy term
            for term (material.kernel_parameters), so k_mu = mu, k_lambda = lambda of (E, nu);
            another material model (corotated, StVK) is matched only in its Lame parameters;
  mass      the same lumped masses (rho V / 4 per node and tet), set explicitly;
  Dirichlet nodes held in all three components: mass 0 and not ACTIVE (VBD leaves them put);
            partially held nodes are refused;
  gravity   the model's vector; dt the caller's (one VBD step per step unless `substeps`);
  tool      (optional, a contact.Tool sphere) a kinematic sphere body at the tool's end-of-step
            pose, frictionless penalty contact through newton's CollisionPipeline with one
            stiffness for all particles, k = kappa * (median contact area of the surface nodes
            within `contact_radius` of the tool's axis; the bench passes Hertz's contact
            radius sqrt(R d) at the final depth): ours is kappa A_i per node with a C2 ramp of
            depth eps.
Arithmetic: VBD runs in float32 (ours in float64); the states are converted on the device at
every step (two trivial kernels, inside the timed step).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from gfem_sim.fem.material import lame_parameters

__all__ = ["NewtonVBDStepper", "unavailable_reason"]


def unavailable_reason() -> str | None:
    """None when newton's SolverVBD can be imported, else why not (for skip messages)."""
    try:
        import newton  # noqa: F401
        from newton.solvers import SolverVBD  # noqa: F401
    except Exception as exc:  # noqa: BLE001 - any import failure means "not available"
        return f"the Newton physics engine (PyPI 'newton') is not importable: {type(exc).__name__}: {exc}"
    return None


@wp.kernel
def _to_float32(x: wp.array(dtype=wp.vec3d), v: wp.array(dtype=wp.vec3d), q: wp.array(dtype=wp.vec3), qd: wp.array(dtype=wp.vec3)):
    i = wp.tid()
    q[i] = wp.vec3(wp.float32(x[i][0]), wp.float32(x[i][1]), wp.float32(x[i][2]))
    qd[i] = wp.vec3(wp.float32(v[i][0]), wp.float32(v[i][1]), wp.float32(v[i][2]))


@wp.kernel
def _to_float64(q: wp.array(dtype=wp.vec3), qd: wp.array(dtype=wp.vec3), x: wp.array(dtype=wp.vec3d), v: wp.array(dtype=wp.vec3d)):
    i = wp.tid()
    x[i] = wp.vec3d(wp.float64(q[i][0]), wp.float64(q[i][1]), wp.float64(q[i][2]))
    v[i] = wp.vec3d(wp.float64(qd[i][0]), wp.float64(qd[i][1]), wp.float64(qd[i][2]))


class NewtonVBDStepper:
    """newton.solvers.SolverVBD on the same mesh, material, masses, Dirichlet nodes and gravity as
    our `model`, stepped through our State objects (see the module docstring)."""

    name = "newton_vbd"

    def __init__(self, model, iterations: int = 10, tool=None, contact_radius: float | None = None, substeps: int = 1):
        import newton

        if iterations < 1 or substeps < 1:
            raise ValueError(f"iterations {iterations} and substeps {substeps} must be >= 1")
        held = model.constrained
        if (held.any(axis=1) & ~held.all(axis=1)).any():
            raise ValueError("newton VBD holds particles in all three components; this model holds some in only one or two")
        mat, mesh = model.material, model.mesh
        self.model = model
        self.iterations = int(iterations)
        self.substeps = int(substeps)
        self.mismatch = _mismatch(mat, tool)
        mu, lam = lame_parameters(mat.youngs_modulus, mat.poisson_ratio)
        builder = newton.ModelBuilder(up_axis=newton.Axis.Z, gravity=tuple(float(g) for g in model.gravity))
        builder.add_soft_mesh(pos=(0.0, 0.0, 0.0), rot=wp.quat_identity(), scale=1.0, vel=(0.0, 0.0, 0.0),
                              vertices=mesh.vertices.tolist(), indices=mesh.tets.ravel().tolist(), density=mat.density,
                              k_mu=mu, k_lambda=lam, k_damp=0.0, add_surface_mesh_edges=False,
                              particle_radius=1e-6 * _size(mesh))  # contact at the node itself, as ours
        inactive = int(newton.ParticleFlags.ACTIVE)
        for i in np.flatnonzero(model.fixed_mask):
            builder.particle_flags[i] = int(builder.particle_flags[i]) & ~inactive
        self.tool_body = self.contact_stiffness = None
        if tool is not None:
            self.contact_stiffness = float(tool.stiffness * _tool_area(model, tool, contact_radius or tool.radius))
            self.tool_body = self._add_tool(builder, tool, self.contact_stiffness)
        builder.color()
        self.newton_model = nm = builder.finalize(device=model.device)
        mass = np.where(model.fixed_mask, 0.0, model.mass_host).astype(np.float32)
        nm.particle_mass.assign(mass)
        nm.particle_inv_mass.assign(np.where(mass > 0, 1.0 / np.maximum(mass, 1e-30), 0.0).astype(np.float32))
        self.collision = self.contacts = None
        if tool is not None:
            nm.soft_contact_ke = self.contact_stiffness  # newton averages it with the shape's ke (the same)
            nm.soft_contact_kd = 0.0
            nm.soft_contact_mu = 0.0
            self.collision = newton.CollisionPipeline(nm)
            self.contacts = self.collision.contacts()
        self.solver = newton.solvers.SolverVBD(nm, iterations=self.iterations)
        self.state_in, self.state_out = nm.state(), nm.state()
        self.control = nm.control()

    @staticmethod
    def _add_tool(builder, tool, stiffness: float) -> int:
        """A kinematic sphere body; its shape's ke equals the particles' (newton averages the
        two), no damping, no friction. Detection reaches 10 % of the radius beyond the surface,
        so nodes that enter the sphere during a step are in the contact list."""
        import newton

        if tool.shape != "sphere":
            raise ValueError(f"the newton VBD peer models sphere tools only, not {tool.shape!r}")
        body = builder.add_body(xform=wp.transform(wp.vec3(*map(float, tool.position)), wp.quat_identity()), is_kinematic=True)
        cfg = newton.ModelBuilder.ShapeConfig(ke=stiffness, kd=0.0, mu=0.0, margin=0.0, gap=0.1 * float(tool.radius), density=0.0)
        builder.add_shape_sphere(body, radius=float(tool.radius), cfg=cfg)
        return body

    def _set_tool(self, control) -> None:
        """The kinematic sphere at the tool's end-of-step pose (our Control's convention), at rest."""
        p = np.asarray(control.tools[0].position, np.float32)
        q = np.array([[p[0], p[1], p[2], 0.0, 0.0, 0.0, 1.0]], np.float32)
        for s in (self.state_in, self.state_out):
            s.body_q.assign(q)
            s.body_qd.zero_()

    def step(self, state_in, state_out, control, dt: float) -> None:
        """Advance our state_in by dt [s] into state_out: `substeps` VBD steps of dt / substeps,
        `iterations` each (newton's own examples substep: VBD converges slowly per step)."""
        n, device = self.model.node_count, self.model.device
        a, b = self.state_in, self.state_out
        wp.launch(_to_float32, dim=n, inputs=[state_in.positions, state_in.velocities, a.particle_q, a.particle_qd], device=device)
        if self.tool_body is not None:
            self._set_tool(control)
        for _ in range(self.substeps):
            contacts = None
            if self.tool_body is not None:
                self.collision.collide(a, self.contacts)
                contacts = self.contacts
            self.solver.step(a, b, self.control, contacts, float(dt) / self.substeps)
            a, b = b, a
        self.state_in, self.state_out = b, a  # a holds the result
        wp.launch(_to_float64, dim=n, inputs=[a.particle_q, a.particle_qd, state_out.positions, state_out.velocities], device=device)
        wp.copy(state_out.damage, state_in.damage)
        state_out.damage_version = state_in.damage_version

    def contact_force(self, positions: np.ndarray, control) -> float:
        """The tool's z force [N] by newton's penalty law at `positions` (pressing down: > 0),
        k * penetration summed over the nodes inside the sphere (the law with a fresh
        detection: contact plane through the nearest surface point)."""
        tool = control.tools[0]
        r = positions - np.asarray(tool.position)
        dist = np.linalg.norm(r, axis=1)
        depth = tool.radius - dist
        inside = depth > 0.0
        normal = r[inside] / dist[inside, None]
        return float(-(self.contact_stiffness * depth[inside, None] * normal).sum(axis=0)[2])


def _size(mesh) -> float:
    lo, hi = mesh.bounds
    return float(np.max(hi - lo))


def _tool_area(model, tool, radius: float) -> float:
    """Median contact area [m^2] of the surface nodes within `radius` [m] of the tool's axis
    (those it will press): the single area newton's uniform contact stiffness stands for."""
    area = model.contact_area.numpy()
    x = model.mesh.vertices
    near = (area > 0) & (np.linalg.norm(x[:, :2] - np.asarray(tool.position)[:2], axis=1) < radius)
    return float(np.median(area[near])) if near.any() else float(np.median(area[area > 0]))


def _mismatch(material, tool) -> str:
    """What differs from our model, in words (empty: nothing but float32)."""
    out = ["float32 arithmetic"]
    if material.model != "neohookean":
        out.append(f"energy: VBD's stable Neo-Hookean against the scene's {material.model} (same Lame parameters, "
                   "same small-strain response)")
    if material.rayleigh_alpha or material.rayleigh_beta:
        out.append("no Rayleigh damping (VBD's k_damp is another damping model; set to 0)")
    if tool is not None:
        out.append("contact: one penalty stiffness for all nodes (ours: kappa A_i per node, C2 ramp), contact planes "
                   "fixed at each step's detection")
    return "; ".join(out)
