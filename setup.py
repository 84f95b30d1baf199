from __future__ import annotations

from pathlib import Path

from setuptools import find_packages, setup

package_name = "microrobot_control"
here = Path(__file__).resolve().parent

# One line per node: '<name> = microrobot_control.nodes.<name>:main'
NODE_SCRIPTS: list[str] = [
    "plant_simulator = microrobot_control.nodes.plant_simulator:main",
    "observer = microrobot_control.nodes.observer:main",
    "controller = microrobot_control.nodes.controller:main",
    "coil_driver = microrobot_control.nodes.coil_driver:main",
    "bag_player = microrobot_control.nodes.bag_player:main",
    "bag_recorder = microrobot_control.nodes.bag_recorder:main",
    "falcon_joystick = microrobot_control.nodes.falcon_joystick:main",
    "chain = microrobot_control.nodes.chain:main",
    "sim_chain = microrobot_control.nodes.sim_chain:main",
]

CONSOLE_SCRIPTS: list[str] = [
    "microrobot = microrobot_control.cli:main",
    "microrobot_arming = microrobot_control.nodes.arming:main",
    *NODE_SCRIPTS,
]


def _files(pattern: str) -> list[str]:
    """Files matching a glob relative to this file, as relative paths."""
    return sorted(str(p.relative_to(here)) for p in here.glob(pattern) if p.is_file())


def _tree(folder: str) -> list[tuple[str, list[str]]]:
    """data_files entries installing every file under folder/ with its sub-folders kept."""
    by_dir: dict[str, list[str]] = {}
    for rel in _files(f"{folder}/**/*"):
        parent = str(Path(rel).parent)
        by_dir.setdefault(f"share/{package_name}/{parent}", []).append(rel)
    return sorted(by_dir.items())


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/config", _files("config/*.yaml") + _files("config/*.xml")),
        (f"share/{package_name}/udev", _files("udev/*.rules")),
        *_tree("bags"),
    ],
    python_requires=">=3.11,<3.13",
    install_requires=[
        "ros-jazzy-rclpy",
        "ros-jazzy-common-interfaces",
        "ros-jazzy-rmw-fastrtps-cpp",
        "numpy",
        "scipy",
        "cvxpy",
        "clarabel",
        "rosbags",
        "mcap",
        "pyyaml",
        "matplotlib",
        "numba",
        "pyftdi",
        "magpylib",
        "threadpoolctl",
    ],
    extras_require={
        "test": ["pytest", "ruff", "mypy", "colcon-common-extensions", "mcap-ros2-support"],
    },
    zip_safe=True,
    maintainer="microrobot_control developers",
    maintainer_email="dev@microrobot-control.invalid",
    description=(
        "Observer-based LMI control of a magnetic microrobot in a 3D vessel, "
        "steered by a Novint Falcon."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": CONSOLE_SCRIPTS,
    },
)
