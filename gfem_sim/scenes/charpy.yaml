# Charpy-like impact test (paper sec. 4.6, Fig. 12-13): a 55 x 10 x 10 mm bar with a 3.3 mm slot
# notch in the middle of its lower face, held at both ends and struck in the middle of the
# upper face by a rigid striker edge (2 mm radius) moving down at 0.5 m/s. A crack starts at the
# notch root and runs up: the bar splits into two pieces. The striker's contact force (the load)
# and the crack-mouth opening (CMOD probe) for a load-CMOD curve (`gfem run charpy --csv charpy.csv`).
name: charpy
description: Notched bar pinned at both ends, struck in the middle; splits in two (paper sec. 4.6).
mesh:
  type: box
  size: [0.055, 0.01, 0.01]
  origin: [-0.0275, -0.005, -0.005]
  remove:  # two element layers deep: one (1.7 mm) let the crack wander, and the split came at a
    # step set by rounding or not at all; two, it runs straight up the same way from any rounding
    - box: {min: [-0.001, -0.006, -0.006], max: [0.001, 0.006, -0.0015]}
material: {model: corotated, youngs_modulus: 2.0e9, poisson_ratio: 0.3, density: 1200.0, tensile_strength: 4.0e7}
# Held at both ends (paper sec. 4.6) by pins along the top edges of the end faces: the pins keep
# their distance, so the bent bar is pulled taut and the last ligament above the crack, which
# the striker presses (and a tensile strength alone never breaks), tears; and they let the ends
# turn, so no bending moment builds up there. Clamped ends instead took the same moment as the
# notched middle and cracked too: a third and fourth piece soon after the split, at a step set by
# rounding (docs/determinism.md).
fixed:
  - box: {min: [-0.0276, -0.006, 0.0049], max: [-0.0274, 0.006, 0.0051]}
  - box: {min: [0.0274, -0.006, 0.0049], max: [0.0276, 0.006, 0.0051]}
tools:  # the striker: a 2 mm radius edge along y (capsule axis = tool x, turned 90 deg about z)
  - {shape: capsule, radius: 0.002, half_length: 0.008, position: [0.0, 0.0, 0.007],
     orientation: [0.0, 0.0, 0.7071067811865476, 0.7071067811865476], velocity: [0.0, 0.0, -0.5]}
probes:
  cmod: {kind: distance, a: {box: {min: [-0.0035, -0.006, -0.0051], max: [-0.0015, 0.006, -0.0049]}},
         b: {box: {min: [0.0015, -0.006, -0.0051], max: [0.0035, 0.006, -0.0049]}}, axis: x}
gravity: [0.0, 0.0, -9.81]
dt: 1.0e-4
steps: 300  # the bar splits at step 192; then each half hangs from its pin (docs/determinism.md)
solver: {name: multigrid, grid: 50/all, preset: vcycle, cycles: 4, newton_iterations: 2}
resolution: 5k
metrics: [pieces]
