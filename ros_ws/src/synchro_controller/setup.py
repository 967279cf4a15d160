from glob import glob

from setuptools import find_packages, setup

package_name = "synchro_controller"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml") + glob("config/*.csv")),
    ],
    install_requires=["setuptools"],
    # `colcon test` runs test/ with pytest
    extras_require={"test": ["pytest"]},
    zip_safe=True,
    maintainer="synchro maintainers",
    maintainer_email="synchro@example.org",
    description="Shift-force campaigns against the synchronizer simulation node, recorded as rosbag2 bags",
    license="MIT",
    entry_points={
        "console_scripts": [
            # `ros2 run synchro_controller controller --campaign FILE` after a colcon build
            "controller = synchro_controller.cli:console_main",
            # from the project's environment
            "synchro-controller = synchro_controller.cli:console_main",
        ],
    },
)
