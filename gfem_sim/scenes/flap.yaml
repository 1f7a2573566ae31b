# A flap of tissue raised from its bed: a thin upright sheet (6 mm wide, 3 mm thick, 40 mm
# tall) attached along its base, its free edge at z = 0. The grasping scene: a grasper's jaws
# close on the edge (tests/test_instruments.py, README: Instruments) and lift or retract it.
name: flap
description: Upright tissue flap attached at its base, free edge at z = 0 (grasping scene).
mesh:
  type: box
  size: [0.006, 0.003, 0.04]
  origin: [-0.003, -0.0015, -0.04]
  split: five
material: {model: neohookean, youngs_modulus: 1.0e4, poisson_ratio: 0.45, density: 1000.0, friction: 0.8}
fixed:
  - slab: {axis: z, end: min, thickness: 1.0e-6}
gravity: [0.0, 0.0, 0.0]
dt: 0.02
steps: 50
solver: {name: direct, newton_tol: 1.0e-8}
resolution: 3000
metrics: [volume_change]
