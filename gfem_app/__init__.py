"""gfem_app: the `gfem` command (cli): run, replay, demo, view, and bench/ (step, wrench, fracture,
tradeoff, stability, peers). The top layer: it may import gfem_ros, gfem_sim and msg_adapters."""
