# A 10 cm cube of soft tissue resting on a rigid table (bottom face fixed), its
# top face at z = 0: the indentation scene (a tool pressed into the top face).
name: block
description: Soft-tissue block on a rigid table, top face at z = 0 (indentation scene).
# The mesh is what a sphere pressed into the top needs for Hertz's force (docs/accuracy.md): five
# tets per cell (the Kuhn split locks at nu = 0.45), cells shrinking towards the top centre, where
# tools press, 8x smaller than at the sides (stronger grading stretches the cells and stiffens
# them), and 30k tets, the fewest that meet the README's sphere (R 1 cm, 0.8 mm) within 10 %.
mesh:
  type: box
  size: [0.1, 0.1, 0.1]
  origin: [-0.05, -0.05, -0.1]
  split: five
  grading: {focus: [0.0, 0.0, 0.0], ratio: 8.0}
material: {model: neohookean, youngs_modulus: 1.0e4, poisson_ratio: 0.45, density: 1000.0}
fixed:
  - slab: {axis: z, end: min, thickness: 1.0e-6}
# No gravity: the table carries the block's weight, and indentation depths are then measured from
# the rest surface, as Hertz's solution assumes.
gravity: [0.0, 0.0, 0.0]
dt: 0.01
steps: 100
solver: {name: multigrid, grid: 50/all}
resolution: 30000
metrics: [volume_change]
