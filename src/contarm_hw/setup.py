from setuptools import find_packages, setup

package_name = "contarm_hw"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="contarm maintainers",
    maintainer_email="maintainers@contarm.dev",
    description="RoboArm driver: Dynamixel Protocol 1.0 through the PIC32 bridge, safety layer, emulator.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "roboarm_node = contarm_hw.roboarm_node:main",
            "emulate = contarm_hw.emulate_cli:main",
        ],
    },
)
