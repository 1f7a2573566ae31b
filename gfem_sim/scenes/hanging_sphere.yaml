# The paper's Fig. 14 / Table 2 test: a soft, nearly incompressible (nu = 0.48) sphere held at
# its top cap, hanging under gravity. Its volume should stay put; the relative volume change
# is the accuracy metric (paper: 19 % for their Galerkin multigrid, 4.3 % stable Neo-Hookean).
name: hanging_sphere
description: Nearly incompressible sphere fixed at the top, hanging under gravity (paper Fig. 14).
mesh: {type: sphere, radius: 0.1}
material: {model: neohookean, youngs_modulus: 2.0e4, poisson_ratio: 0.48, density: 1000.0}
fixed:
  - slab: {axis: z, end: max, thickness: 0.02}
gravity: [0.0, 0.0, -9.81]
dt: 0.01
steps: 100
solver: {name: multigrid, grid: 50/all}
resolution: 5k
metrics: [volume_change]
