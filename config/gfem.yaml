# Parameters of gfem_node (their defaults): gfem_node --ros-args --params-file config/gfem.yaml
# Ranges and meaning: gfem_ros/parameters.py (also `ros2 param describe /gfem <name>`).
gfem:
  ros__parameters:
    scene: block  # read-only
    resolution: 5k  # read-only
    device: cpu  # read-only
    grid: ''  # read-only
    newton_iterations: 0  # read-only
    newton_tol: 0.0  # read-only
    solver_preset: ''  # read-only
    tolerance: 0.0  # read-only
    contact_smoothing: 0.5  # read-only
    rate_hz: 100.0
    catch_up_steps: 0  # read-only
    haptic_rate_hz: 1000.0
    mesh_publish_hz: 30.0
    marker_hz: 5.0
    world_frame: world
    instruments: [tool]  # read-only; each name <n> has <n>_frame, <n>_shape, ... and topics <n>/...
    tool_frame: tool
    tool_shape: sphere  # read-only
    tool_radius: 0.005  # read-only
    tool_friction: -1.0  # read-only
    tool_jaw_length: 0.02  # read-only
    tool_max_jaw_angle: 1.0  # read-only
    max_force: 10.0
    force_scale: 1.0
    pose_scale: 1.0
    pose_offset: [0.0, 0.0, 0.0]
    pose_frame: world
    workspace_margin: 0.1
    max_pose_jump: 0.02
    max_stamp_lead: 0.5
    max_stamp_age: 1.0
    cut_direction: [0.0, 0.0, -1.0]
    cut_depth: 0.02
    record: ''  # read-only
    record_layout: file  # read-only
    record_split_s: 0.0  # read-only
    stiffness_every: 1
    material: ''  # read-only; ductile: clay-like (dents stay)
    tool_mode: contact  # contact or brush (grab and drag what the tool touches)
    brush_reach: 0.0  # read-only; 0: the tool radius
    anchor_stiffness: 100.0  # read-only
    export_dir: exports
    haptic_renderer: process  # read-only; process | thread | remote (gfem_haptics renders tool/local_model)
    haptic_priority: normal  # read-only; normal | nice | fifo (the renderer process's scheduling)
