# A ball of modelling clay stuck to a table (the paper's sculpting set-up, sec. 4.4-4.5): tools
# dent it, anchors pin it, a knife cuts it. Ductile material: plastic flow above 1 % strain, so a
# dent stays (plasticity.py). No gravity: at this yield stress (~1 kPa) a real ball would slowly
# slump under its own weight; leaving it out makes every permanent deformation the tool's, and
# dent depths are measured from the rest surface.
name: ball
description: Clay-like ductile ball (R = 3 cm) stuck to a table; dent it with --tool sphere --indent.
mesh: {type: sphere, radius: 0.03, center: [0.0, 0.0, 0.0]}
material: {model: neohookean, youngs_modulus: 1.0e5, poisson_ratio: 0.45, density: 1500.0,
           yield_strain: 0.01, hardening: 0.05}
fixed:
  - slab: {axis: z, end: min, thickness: 0.006}
gravity: [0.0, 0.0, 0.0]
dt: 0.01
steps: 200
solver: {name: multigrid, grid: 50/all}
resolution: 5k
metrics: [volume_change]
