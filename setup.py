"""Python packaging of the tube_arrange ROS package (catkin idiom: src/ layout)."""

from catkin_pkg.python_setup import generate_distutils_setup
from setuptools import setup

setup(
    **generate_distutils_setup(
        packages=[
            "tube_common",
            "tube_planner_daemon",
            "tube_exec",
            "yumi_sim",
            "tube_vision",
            "launch_py",
        ],
        package_dir={"": "src", "launch_py": "launch_py"},
        python_requires=">=3.11",
        entry_points={
            "console_scripts": [
                "tube-bringup = launch_py.bringup:main",
                "tube-plan = tube_planner_daemon.cli:main",
                "tube-planner-daemon = tube_planner_daemon.node:main",
                "tube-exec = tube_exec.node:main",
                "tube-arrange = tube_exec.arrange_cli:main",
                "yumi-sim = yumi_sim.node:main",
                "tube-vision = tube_vision.cli:main",
                "tube-vision-node = tube_vision.node:main",
            ]
        },
    )
)
