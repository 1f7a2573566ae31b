"""gfem: one ament_python package (colcon) that is also a plain pip package."""

from glob import glob

from setuptools import find_packages, setup

package_name = "gfem"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(include=["gfem_sim*", "gfem_ros*", "gfem_app*", "msg_adapters*"]),
    package_data={"gfem_sim.scenes": ["*.yaml"], "gfem_ros.recording": ["definitions/*/msg/*"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
    ],
    # What the package needs to run (`pip install .` alone gives a working `gfem run`); the exact
    # pins of a reproducible set-up are requirements.txt + constraints.txt (the Makefile's venv).
    install_requires=[
        "numpy>=2.0", "scipy>=1.13", "warp-lang>=1.19,<1.20", "trimesh>=4.0", "rtree>=1.0", "meshio>=5.3", "pyyaml>=6.0",
        "mcap>=1.2", "mcap-ros2-support>=0.5", "rerun-sdk==0.41.0", "matplotlib>=3.8",
        # ROS 2 Jazzy from PyPI, the design card's meta-packages (newer versions belong to a later distro)
        "ros-jazzy-rclpy[fastrtps]==7.1.6", "ros-jazzy-common-interfaces==5.3.6",
    ],
    extras_require={"peers": ["newton==1.8.0"], "test": ["pytest>=8", "hypothesis>=6"]},
    zip_safe=True,
    maintainer="gfem developers",
    maintainer_email="gfem@example.org",
    description="Galerkin multigrid + graph-based FEM soft-tissue simulation for haptics, as a ROS 2 node",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "gfem = gfem_app.cli:main",
            "gfem_node = gfem_ros.node:main",
            "gfem_teleop = gfem_ros.teleop:main",
            "gfem_haptics = gfem_ros.haptics.remote:main",
            # Rerun finds external importers on PATH by these prefixes ("rerun-loader-" before 0.32)
            "rerun-importer-gfem = gfem_app.view:rerun_loader_main",
            "rerun-loader-gfem = gfem_app.view:rerun_loader_main",
        ],
    },
)
