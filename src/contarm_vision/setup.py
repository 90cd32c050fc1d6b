from setuptools import find_packages, setup

package_name = "contarm_vision"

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
    description="Stereo LED tracking of a continuum arm's end effector.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "stereo_node = contarm_vision.stereo_node:main",
            "render = contarm_vision.vision_cli:render_main",
            "calibrate = contarm_vision.vision_cli:calibrate_main",
        ],
    },
)
