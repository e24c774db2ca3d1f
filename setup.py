"""biped_planner: ament_python package (also installs with plain pip)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "biped_planner"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["tests"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("msg_config/config/*.yaml") + glob("config/*.params.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"share/{PACKAGE}/urdf", glob("urdf/*.urdf")),
        (f"share/{PACKAGE}/library", glob("library/manifest.json")),
        (f"share/{PACKAGE}/library/points", glob("library/points/*.npz")),
        (f"share/{PACKAGE}/library", glob("library/walk_pieces.json")),
        (f"share/{PACKAGE}/library/walk_pieces", glob("library/walk_pieces/*.npz")),
    ],
    install_requires=["setuptools", "numpy", "casadi>=3.6", "PyYAML"],
    zip_safe=True,
    maintainer="biped_planner developers",
    maintainer_email="dev@biped-planner.invalid",
    description="Multiphase direct-collocation gait planner for a seven-link planar biped (ROS 2 Jazzy)",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "biped-planner = biped_planner.cli:main",
            "biped_planner_node = biped_planner.ros.node:main",
            "biped-planner-main = biped_planner.main_job:main",
        ],
    },
)
