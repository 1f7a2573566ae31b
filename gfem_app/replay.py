"""`gfem replay`: re-simulate a recorded session and compare it with the recording.

A node session is replayed from its step topics (gfem_ros.recording.session); a `gfem run
--record` session by re-running the run with its recorded arguments.
"""

from __future__ import annotations

import numpy as np

from gfem_app.run import run_scene
from gfem_ros.recording import session
from gfem_ros.recording.reader import read_messages
from gfem_ros.recording.session import STEP_WRENCH
import msg_adapters as adapt

__all__ = ["replay"]


def replay(path, device: str = "cpu", progress: bool = True, export_dir=None) -> dict:
    """Replay `path` (see the module); returns the deviations (`session.replay`'s fields). A node
    session's saves are written again into `export_dir` (None: not written)."""
    run = session.run_arguments(path)
    if run is not None:
        return _replay_run(path, run, device)
    return session.replay(path, device=device, progress=progress, export_dir=export_dir)


def _replay_run(path, args: dict, device: str) -> dict:
    """Re-run `gfem run` with the recorded arguments and compare the two recordings in order."""
    import tempfile
    from pathlib import Path

    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import deserialize_message

    args = dict(args, device=device)
    with tempfile.TemporaryDirectory() as tmp:
        again = Path(tmp) / "again.mcap"
        run_scene(**args, progress=False, record=again)

        def streams(p):
            out = {"wrench": [], "points": [], "mesh": []}
            for topic, _, _, data in read_messages(p):
                if topic == STEP_WRENCH:
                    out["wrench"].append(adapt.wrench_from_msg(deserialize_message(data, WrenchStamped))[0])
                elif topic == "/surface_points":
                    out["points"].append(adapt.pointcloud2_points(data))
                elif topic == "/surface_mesh":
                    out["mesh"].append(adapt.mesh_from_cdr(data)[1])
            return out

        a, b = streams(path), streams(again)
    force_max = max((float(np.linalg.norm(f)) for f in a["wrench"]), default=0.0)
    wrench_dev = max((float(np.linalg.norm(f - g)) for f, g in zip(a["wrench"], b["wrench"])), default=0.0)
    same_shape = len(a["points"]) == len(b["points"]) and all(p.shape == q.shape for p, q in zip(a["points"], b["points"]))
    vertex_dev = max((float(np.abs(p - q).max()) for p, q in zip(a["points"], b["points"]) if p.shape == q.shape and p.size), default=0.0)
    topology_ok = same_shape and len(a["mesh"]) == len(b["mesh"]) and all(np.array_equal(F, G) for F, G in zip(a["mesh"], b["mesh"]))
    return {
        "session": str(path), "kind": "gfem run", "device": device, "steps": len(a["points"]), "surface_frames": len(a["points"]),
        "topologies": len(a["mesh"]), "wrench_max_deviation_n": wrench_dev, "wrench_max_n": force_max,
        "wrench_max_relative_deviation": wrench_dev / force_max if force_max > 0 else 0.0,
        "surface_max_deviation_m": vertex_dev, "topology_reproduced": bool(topology_ok),
    }
