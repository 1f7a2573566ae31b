"""The finite-element physics, one concept per module: material parameters, elasticity (energies,
forces, Hessians), edge_energy (the graph-based edge form), assembly (the backward-Euler system),
plasticity, fracture (stress damage and cuts), contact (rigid tools), attachments (anchors, grab)."""
