from glob import glob

from setuptools import find_packages, setup

package_name = "synchro_sim_node"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    # `colcon test` runs test/ with pytest
    extras_require={"test": ["pytest"]},
    zip_safe=True,
    maintainer="synchro maintainers",
    maintainer_email="synchro@example.org",
    description="Real-time, scaled and lockstep ROS 2 simulation node of a gearbox synchronizer",
    license="MIT",
    entry_points={
        "console_scripts": [
            # `ros2 run synchro_sim_node simulation_node` after a colcon build
            "simulation_node = synchro_sim_node.simulation_node:main",
            # from the project's environment
            "synchro-node = synchro_sim_node.simulation_node:main",
        ],
    },
)
