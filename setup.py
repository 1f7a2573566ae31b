"""gfem: one ament_python package (colcon) that is also a plain pip package."""

from glob import glob

from setuptools import setup

package_name = "gfem"

setup(
    name=package_name,
    version="0.1.0",
    packages=["gfem_sim", "gfem_sim.peers", "gfem_sim.scenes", "gfem_ros", "msg_adapters"],
    package_data={"gfem_sim.scenes": ["*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],  # pinned runtime dependencies: requirements.txt
    zip_safe=True,
    maintainer="gfem developers",
    maintainer_email="gfem@example.org",
    description="Galerkin multigrid + graph-based FEM soft-tissue simulation for haptics, as a ROS 2 node",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "gfem = gfem_sim.cli:main",
            "gfem_node = gfem_ros.node:main",
            "gfem_teleop = gfem_ros.teleop:main",
            # Rerun finds external importers on PATH by these prefixes ("rerun-loader-" before 0.32)
            "rerun-importer-gfem = gfem_ros.viewer:rerun_loader_main",
            "rerun-loader-gfem = gfem_ros.viewer:rerun_loader_main",
        ],
    },
)
