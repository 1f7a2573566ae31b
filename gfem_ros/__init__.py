"""gfem_ros: the thin rclpy node around gfem_sim (parameters, topics, threads; no physics)."""
