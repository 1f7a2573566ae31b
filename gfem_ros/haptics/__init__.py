"""The haptic renderer outside the simulation's interpreter.

    shared    the shared-memory channel between the simulation and a renderer on the same host
              (seqlocked snapshots of the local contact model, settings, the renderer's status,
              the log of the wrenches it published)
    renderer  the ROS node that renders tool/contact_wrench at 1 kHz from the latest local
              contact model and the device's pose (gfem_sim.haptics: clamped, passive)
    child     the renderer as the node's child process, fed through `shared`
    process   the node's side: starts, feeds, watches and stops the child
    remote    `gfem_haptics`: the renderer on another host, fed by the tool/local_model topic
"""
