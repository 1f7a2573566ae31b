# The locality scene (the paper's comparison with Kelvinlets, Fig. 11): a soft tuning fork whose
# two 20 cm prongs lie side by side, 6 mm apart (about one element), joined only at the base,
# whose back face is clamped. Close in space, the prongs are 40 cm apart along the body: pushing
# one tip should barely move the other. Nothing moves unless pushed (no gravity); push a tip
# with Control.external_force or a tool. tests/test_locality.py and docs/locality.md measure
# it, with the paper's geodesic handles and with a Euclidean clustering that fails it.
name: fork
description: Two prongs side by side, joined only at a clamped base (locality of a push).
mesh: {type: fork, prong_length: 0.2, thickness: 0.03, gap: 0.006, base_length: 0.03}
material: {model: neohookean, youngs_modulus: 5.0e4, poisson_ratio: 0.45, density: 1000.0}
fixed:
  - slab: {axis: x, end: min, thickness: 1.0e-6}
gravity: [0.0, 0.0, 0.0]
dt: 0.01
steps: 100
solver: {name: multigrid, grid: 50/all, preset: paper, newton_iterations: 1}
resolution: 5k
