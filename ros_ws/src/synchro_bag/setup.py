from glob import glob

from setuptools import find_packages, setup

package_name = "synchro_bag"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        # viewer layouts (Foxglove, PlotJuggler): share/synchro_bag/layouts/
        ("share/" + package_name + "/layouts", glob("layouts/*")),
    ],
    install_requires=["setuptools"],
    # `colcon test` runs test/ with pytest
    extras_require={"test": ["pytest"]},
    zip_safe=True,
    maintainer="synchro maintainers",
    maintainer_email="synchro@example.org",
    description="Bag tools for synchronizer runs: info, analyze, plot, compare, replay, play, report, recover",
    license="MIT",
    entry_points={
        "console_scripts": [
            # `ros2 run synchro_bag synchro_bag ...` after a colcon build
            "synchro_bag = synchro_bag.cli:main",
            # from the project's environment
            "synchro-bag = synchro_bag.cli:main",
        ],
    },
)
