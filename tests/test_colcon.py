"""`colcon build` of the package, as setup.cfg and the README claim it works: colcon from PyPI in a
throwaway virtualenv, the repository copied into a throwaway workspace, and the installed
`lib/gfem/gfem_node` run from the install space (`ros2 run gfem gfem_node` runs that file).

The throwaway venv sees this environment's packages through a .pth file (rclpy, numpy, warp: what
a ROS 2 workspace gets from the system Python), so colcon's interpreter, which the installed
scripts run on, can import the node. Needs PyPI: without it this test fails, it does not skip.
"""

import os
from pathlib import Path
import shutil
import subprocess
import sys
import sysconfig

REPO = Path(__file__).resolve().parents[1]
# What is not the package's source: outputs of builds, tests and the Makefile's venv.
NOT_SOURCE = shutil.ignore_patterns(".git", ".venv", ".cache", ".gpu", "__pycache__", "*.egg-info", ".pytest_cache",
                                    ".hypothesis", "build", "install", "log", "sessions", "exports")


def _run(cmd, timeout, **kwargs):
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kwargs)
    assert done.returncode == 0, f"{cmd[:3]} exited {done.returncode}:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


def test_colcon_builds_the_package_and_the_installed_node_runs(tmp_path):
    venv = tmp_path / "colcon-venv"
    _run([sys.executable, "-m", "venv", str(venv)], 120)
    python = venv / "bin" / "python"
    site = Path(_run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], 60).stdout.strip())
    paths = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    (site / "gfem_environment.pth").write_text("".join(f"{p}\n" for p in paths))
    _run([str(python), "-m", "pip", "install", "--disable-pip-version-check", "--quiet", "colcon-common-extensions"], 300)

    ws = tmp_path / "ws"
    shutil.copytree(REPO, ws / "src" / "gfem", ignore=NOT_SOURCE)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    build = _run([str(venv / "bin" / "colcon"), "build", "--event-handlers", "console_direct-"], 300, cwd=ws, env=env)
    assert "Summary: 1 package finished" in build.stdout + build.stderr, build.stdout[-2000:]

    install = ws / "install"
    node = install / "gfem" / "lib" / "gfem" / "gfem_node"
    assert node.is_file() and os.access(node, os.X_OK)
    assert (install / "gfem" / "share" / "gfem" / "package.xml").is_file()
    assert (install / "gfem" / "share" / "gfem" / "config" / "gfem.yaml").is_file()
    assert (install / "gfem" / "share" / "ament_index" / "resource_index" / "packages" / "gfem").is_file()
    # As a user runs it: the workspace sourced (AMENT_PREFIX_PATH, PYTHONPATH), then the script.
    ran = _run(["bash", "-c", f'source "{install}/setup.bash" && "{node}" --help'], 120, cwd=tmp_path, env=env)
    assert ran.stdout.startswith("usage: gfem_node") and "max_stamp_age" in ran.stdout, ran.stdout
    # ...and it is the installed copy that ran, not this checkout.
    where = _run(["bash", "-c", f'source "{install}/setup.bash" && python -c "import gfem_ros; print(gfem_ros.__file__)"'],
                 60, cwd=tmp_path, env=env)
    assert Path(where.stdout.strip()).is_relative_to(install), where.stdout
    # The shipped tf2_msgs definition is installed with the package (sessions record /tf).
    assert list(install.glob("gfem/lib/python*/site-packages/gfem_ros/recording/definitions/tf2_msgs/msg/TFMessage.msg"))
