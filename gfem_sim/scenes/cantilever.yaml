# A 1 m beam of 0.1 m x 0.1 m section, clamped at x = 0, bending under its own weight.
# Statically (`gfem run cantilever --static`) its tip deflection is compared with
# Euler-Bernoulli, q L^4 / (8 E I): 1.47 cm here, 1.5 % of the length (small deflection).
name: cantilever
description: Beam clamped at one end, bending under gravity (Euler-Bernoulli reference).
# Linear tets lock in bending; five tets per cell lock half as much as the Kuhn split, and at 20k
# tets (7 cells across) the tip is within 5 % of beam theory (docs/accuracy.md).
mesh: {type: beam, length: 1.0, width: 0.1, height: 0.1, split: five}
material: {model: corotated, youngs_modulus: 1.0e8, poisson_ratio: 0.3, density: 1000.0}
fixed:
  - slab: {axis: x, end: min, thickness: 1.0e-6}
gravity: [0.0, 0.0, -9.81]
dt: 0.005
steps: 200
solver: {name: multigrid, grid: 50/all}
resolution: 20000
metrics: [tip_deflection]
