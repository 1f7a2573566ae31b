# Parameters of gfem_node: gfem_node --ros-args --params-file config/gfem.yaml
gfem:
  ros__parameters:
    scene: hanging_sphere
    device: cpu
    resolution: 5k
    rate_hz: 100.0
