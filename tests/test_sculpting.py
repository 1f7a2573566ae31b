"""Sculpting: the ductile material (plasticity.py), anchors and the brush (attachments.py), export.

The return map is checked on one tet against closed-form answers; the dent, the anchors and the
brush on the built-in `ball` (clay, R = 3 cm) and `block` scenes through `Simulation`, the object
the node drives.
"""

import json
import subprocess
import sys

import numpy as np
import pytest
import warp as wp

from gfem_app.cli import run_scene
from gfem_sim.fem.plasticity import return_map
from gfem_sim.scene.scene import load_scene
from gfem_sim.simulation import device_tool, Simulation

REST = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # Dm = I


def _map_once(F, yield_strain=0.01, hardening=0.0, fp_inv=None, alpha=0.0):
    """Run the return map on one tet deformed by F (rest edge matrix I): (Fp^-1, alpha, dm_inv)."""
    dev = "cpu"
    x = wp.array(REST @ np.asarray(F).T, dtype=wp.vec3d, device=dev)
    fp = wp.array([np.eye(3) if fp_inv is None else fp_inv], dtype=wp.mat33d, device=dev)
    a = wp.array([alpha], dtype=wp.float64, device=dev)
    dm_inv = wp.array([np.eye(3)], dtype=wp.mat33d, device=dev)
    edges = wp.array(np.arange(6, dtype=np.int32).reshape(1, 6), dtype=wp.int32, device=dev)
    damage = wp.zeros(6, dtype=wp.int32, device=dev)
    wp.launch(return_map, dim=1, inputs=[x, wp.array([wp.vec4i(0, 1, 2, 3)], dtype=wp.vec4i, device=dev),
                                         wp.array([np.eye(3)], dtype=wp.mat33d, device=dev), yield_strain, hardening, -1.0, edges],
              outputs=[fp, a, dm_inv, damage], device=dev)
    return fp.numpy()[0], float(a.numpy()[0]), dm_inv.numpy()[0]


def _equivalent_strain(Fe):
    eps = np.log(np.linalg.svd(Fe, compute_uv=False))
    dev = eps - eps.mean()
    return np.sqrt(2.0 / 3.0) * np.linalg.norm(dev)


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


@pytest.mark.parametrize("hardening", [0.0, 0.5])
def test_return_map_of_a_volume_preserving_stretch_is_the_closed_form(hardening):
    # F = diag(l, l^-1/2, l^-1/2): Hencky strain ln l (1, -1/2, -1/2), equivalent strain ln l. Linear
    # hardening returns it to y0 + h alpha with alpha = (ln l - y0) / (1 + h).
    lam, y0 = 1.05, 0.01
    F = np.diag([lam, lam ** -0.5, lam ** -0.5])
    fp_inv, alpha, dm_inv = _map_once(F, y0, hardening)
    assert alpha == pytest.approx((np.log(lam) - y0) / (1.0 + hardening), rel=1e-12)
    assert np.linalg.det(fp_inv) == pytest.approx(1.0, abs=1e-12)  # isochoric flow: volume kept
    Fe = F @ fp_inv
    assert _equivalent_strain(Fe) == pytest.approx(y0 + hardening * alpha, rel=1e-10)  # on the yield surface
    assert np.allclose(dm_inv, fp_inv, atol=1e-14)  # Dm^-1 Fp^-1 with Dm = I


def test_below_yield_and_pure_dilation_do_not_flow():
    _, alpha, dm_inv = _map_once(np.diag([1.005, 1.005 ** -0.5, 1.005 ** -0.5]), 0.01)
    assert alpha == 0.0 and np.array_equal(dm_inv, np.eye(3))
    _, alpha, _ = _map_once(1.2 * np.eye(3), 0.01)  # J2 flow: the volumetric part never yields
    assert alpha == 0.0


def test_return_map_is_frame_indifferent_and_idempotent():
    # A rigid rotation is no strain (an additive small-strain split would call it plastic); a
    # rotated deformation flows exactly as much; a returned state does not flow again (a step
    # rolled back and retaken sees the same plastic state).
    Q = _rotation([1.0, 2.0, 0.5], 1.1)
    _, alpha, _ = _map_once(Q, 0.01)
    assert alpha == 0.0
    F = np.array([[1.0, 0.12, 0.0], [0.0, 1.0, 0.03], [0.0, 0.0, 1.0]])  # simple shear
    fp_a, alpha_a, _ = _map_once(F, 0.01)
    fp_b, alpha_b, _ = _map_once(Q @ F, 0.01)
    assert alpha_a > 0.0 and alpha_b == pytest.approx(alpha_a, rel=1e-10)
    assert np.allclose(fp_a, fp_b, atol=1e-10)  # Fp lives in the rest frame: rotations do not touch it
    fp_c, alpha_c, _ = _map_once(F, 0.01, fp_inv=fp_a, alpha=alpha_a)
    assert alpha_c == pytest.approx(alpha_a, abs=1e-12) and np.allclose(fp_c, fp_a, atol=1e-12)


def test_dent_stays_grows_past_yield_and_keeps_the_volume():
    # Press the 5 mm sphere into the clay ball and withdraw it (cli.indent_schedule). Below yield
    # the surface springs back: after 30 settling steps the residual elastic motion is ~4e-8 m, so
    # 1 um (25x that, 100x below the smallest dent past yield) is "zero". Past yield the dent
    # grows with the indentation. Volume: plastic flow is isochoric by construction, so only the
    # elastic residual changes it; 1e-3 is 40x tighter than the hanging sphere's accuracy goal
    # (paper Table 2: 4.3 % for a converged stable Neo-Hookean) and ~400x what is measured.
    runs = {d: run_scene("ball", steps=100, device="cpu", resolution="5k", tool="sphere", indent=d, progress=False)
            for d in (0.0001, 0.001, 0.002)}
    for r in runs.values():
        assert r["finite"] and abs(r["volume_change"]) < 1e-3, r
    below = runs[0.0001]
    assert below["plastic_tets"] == 0 and abs(below["dent_depth_m"]) < 1e-6, below
    dents = [runs[d]["dent_depth_m"] for d in (0.001, 0.002)]
    assert 1e-4 < dents[0] < dents[1] < 0.002, dents  # permanent, growing, less than the indentation
    assert runs[0.001]["plastic_tets"] < runs[0.002]["plastic_tets"]


def test_gfem_run_reports_the_dent():
    # The check, as a user types it (fewer steps: the press-hold-withdraw schedule scales).
    out = subprocess.run([sys.executable, "-m", "gfem_app.cli", "run", "ball", "--tool", "sphere", "--indent", "0.002",
                          "--material", "ductile", "--steps", "60", "--device", "cpu", "--json"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["dent_depth_m"] > 1e-4 and result["plastic_tets"] > 0, result
    assert "hertz_force_n" not in result  # Hertz's answer is elastic: not reported for a plastic run


@pytest.fixture(scope="module")
def device():
    import gfem_sim

    return gfem_sim.init("cpu")


def _sim(scene_name, device, **kwargs):
    """The scene as gfem_node steps it (its default solver: the scene's, preset accurate)."""
    scene = load_scene(scene_name, resolution=kwargs.pop("resolution", 2000))
    return Simulation(scene, device, device_tool(scene), **kwargs)


def test_anchor_pins_moves_and_releases(device):
    sim = _sim("block", device)
    X = sim.scene.mesh.vertices
    centre = np.array([0.02, 0.0, 0.0])
    sim.pin(1, centre, 0.02)
    report = sim.step()
    assert report.anchor_events and "pinned" in report.anchor_events[0], report.anchor_events
    nodes = sim.attachments.anchors[1].nodes
    lift = np.array([0.0, 0.0, 0.002])
    for k in range(30):  # retraction: the same id and size moves the anchor, 2 mm up over 10 steps
        sim.pin(1, centre + lift * min(1.0, (k + 1) / 10), 0.02)
        report = sim.step()
        assert not report.rolled_back
    x = sim.positions()
    # Springs, not constraints: the tracking error is f / k with k = 100 E h (attachments.py),
    # measured 1.5 % of the 2 mm pull; 5 % bounds it. The anchored nodes move as one.
    err = np.linalg.norm(x[nodes] - sim.attachments.anchors[1].targets, axis=1).max()
    assert err < 0.05 * 0.002, err
    assert np.allclose((x[nodes] - X[nodes]).mean(axis=0), lift, atol=0.05 * 0.002)
    far = np.linalg.norm(X - centre, axis=1) > 0.06  # the far side of the block barely follows
    assert np.abs(x[far] - X[far]).max() < 0.5 * 0.002
    sim.release(1)
    report = sim.step()
    assert report.anchor_events == ["anchor 1: released 1"] and not sim.attachments.anchors
    for _ in range(60):
        sim.step()
    assert np.abs(sim.positions() - X).max() < 0.05 * 0.002  # elastic: it springs back once released


def test_anchor_outside_the_body_is_reported_not_raised(device):
    sim = _sim("block", device)
    sim.pin(7, [1.0, 1.0, 1.0], 0.01)
    report = sim.step()
    assert report.anchor_events and "not pinned" in report.anchor_events[0] and not sim.attachments.anchors
    with pytest.raises(Exception, match="radius"):
        sim.pin(7, [0.0, 0.0, 0.0], -1.0)  # bad input is refused in the caller's thread


def _press_then_pull(sim, pull=0.004, mode="brush"):
    top = sim.scene.mesh.vertices[:, 2].max()
    p0 = np.array([0.0, 0.0, top + sim.tool.radius - 0.004])  # 4 mm into the top (the lattice top is coarse)
    q = [0.0, 0.0, 0.0, 1.0]
    sim.set_tool_pose(p0, q)
    sim.set_tool_mode(mode)
    first = sim.step()
    for k in range(30):
        sim.set_tool_pose(p0 + np.array([0.0, 0.0, pull]) * min(1.0, (k + 1) / 15), q)
        report = sim.step()
        assert not report.rolled_back
    return first, report, top


def test_brush_drags_the_surface_and_the_clay_keeps_it(device):
    sim = _sim("ball", device)
    first, pulled, top = _press_then_pull(sim)
    assert any("grabbed" in e for e in first.anchor_events), first.anchor_events
    rise = sim.positions()[:, 2].max() - top
    # The grabbed nodes follow the tool up 4 mm (tracking error f / k, as for anchors); the force
    # on the tool is the clay pulling it back down, and the haptic model feels that stiffness.
    assert rise > 0.9 * 0.004, rise
    assert pulled.force[2] < -0.1, pulled.force
    assert sim.local_model.stiffness[2, 2] < 0.0
    sim.set_tool_mode("contact")
    sim.set_tool_pose(sim.tool.position + np.array([0.0, 0.0, 0.02]), [0.0, 0.0, 0.0, 1.0])
    report = sim.step()
    assert "brush: released" in report.anchor_events
    for _ in range(50):
        sim.step()
    # Clay: a permanent bump where it was pulled, over half the pull (measured 3.2 of 4 mm).
    assert sim.positions()[:, 2].max() - top > 0.5 * 0.004
    assert sim.state.plastic_strain().max() > 0.0


def test_contact_mode_does_not_drag(device):
    sim = _sim("ball", device)
    _press_then_pull(sim, mode="contact")
    assert sim.positions()[:, 2].max() - sim.scene.mesh.vertices[:, 2].max() < 1e-4  # the tool just leaves


def test_ductile_fracture_breaks_edges_past_the_plastic_limit(device):
    from dataclasses import replace

    scene = load_scene("ball", resolution="5k")
    scene = replace(scene, material=replace(scene.material, fracture_strain=0.2))
    sim = Simulation(scene, device, device_tool(scene), solver_overrides={"newton_iterations": 2})
    top = scene.mesh.vertices[:, 2].max()
    q = [0.0, 0.0, 0.0, 1.0]
    for k in range(40):
        sim.set_tool_pose([0.0, 0.0, top + sim.tool.radius - 0.004 * min(1.0, (k + 1) / 20)], q)
        report = sim.step()
        assert report.finite
    alpha = sim.state.plastic_strain()
    broken = alpha >= 0.2
    damage = sim.state.damage.numpy()
    assert broken.any() and report.damaged_edges > 0
    assert np.all(damage[sim.model.mesh.tet_edges[broken]] == 1)  # every edge of a tet past the limit
    assert sim.visual.to_trimesh(sim.positions()).is_watertight


def test_export_writes_a_watertight_surface_that_loads_back_as_a_rest_shape(device, tmp_path):
    from gfem_sim.scene.scene import load_scene as load

    sim = _sim("ball", device, resolution="5k")
    top = sim.scene.mesh.vertices[:, 2].max()
    q = [0.0, 0.0, 0.0, 1.0]
    for k in range(20):  # a dent
        sim.set_tool_pose([0.0, 0.0, top + sim.tool.radius - 0.002 * min(1.0, (k + 1) / 10)], q)
        sim.step()
    sim.set_tool_pose([0.0, 0.0, top + 0.02], q)
    for _ in range(10):
        sim.step()
    out = sim.export(tmp_path, "dented")
    assert out["watertight"]
    import trimesh

    surface = trimesh.load(out["surface"], process=True)  # merged on reading: one closed shell
    assert surface.is_watertight
    (tmp_path / "dented.yaml").write_text(
        "name: dented\nmesh: {type: file, path: dented.vtu}\n"
        "material: {model: neohookean, youngs_modulus: 1.0e5, poisson_ratio: 0.45, density: 1500.0}\n")
    again = load(tmp_path / "dented.yaml")
    assert again.mesh.tet_count == sim.model.tet_count
    assert np.allclose(again.mesh.vertices, sim.positions(), atol=1e-12)  # the sculpted shape is the new rest shape
    import meshio

    cells = meshio.read(out["tet_mesh"]).cell_data
    assert np.allclose(cells["plastic_strain"][0], sim.state.plastic_strain())


def test_ductile_ball_is_stable_at_the_node_rate(device):
    # The node's default rate (100 Hz, dt = 10 ms) with its default solver; a palpating
    # tool pressing 6 mm (plastic flow in every press) at up to 0.1 m/s: no step may diverge.
    sim = _sim("ball", device, resolution="5k")
    top = sim.scene.mesh.vertices[:, 2].max()
    q = [0.0, 0.0, 0.0, 1.0]
    for k in range(100):
        depth = 0.003 * (1.0 - np.cos(2 * np.pi * k * sim.dt / 0.4))  # 0..6 mm, 0.4 s period
        sim.set_tool_pose([0.0, 0.0, top + sim.tool.radius - depth], q)
        report = sim.step()
        assert report.finite and not report.rolled_back, k
    assert sim.rollbacks == 0 and sim.state.plastic_strain().max() > 0.0
