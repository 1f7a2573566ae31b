# The paper's steak (Fig. 8): a slab of soft tissue clamped at one end and pulled at the other
# until it tears apart.
name: steak
description: Soft slab clamped at one end, pulled at the other until it tears (paper Fig. 8).
mesh:  # a nick in one side at mid-length starts the tear, as a flaw in real tissue does
  type: box
  size: [0.2, 0.08, 0.02]
  origin: [0.0, -0.04, -0.01]
  remove:
    - box: {min: [0.095, -0.041, -0.011], max: [0.105, -0.028, 0.011]}
material: {model: neohookean, youngs_modulus: 5.0e4, poisson_ratio: 0.45, density: 1050.0, tensile_strength: 1.0e4}
fixed:
  - slab: {axis: x, end: min, thickness: 0.005}
moving:
  - region: {slab: {axis: x, end: max, thickness: 0.005}}
    velocity: [0.1, 0.0, 0.0]
gravity: [0.0, 0.0, 0.0]
dt: 0.005
steps: 200
solver: {name: multigrid, grid: 50/all, preset: vcycle, cycles: 2, newton_iterations: 2}
resolution: 5k
metrics: [pieces]
