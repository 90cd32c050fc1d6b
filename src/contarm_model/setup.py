from setuptools import find_packages, setup

package_name = "contarm_model"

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
    description="NARX identification of continuum-arm dynamics, trained with Levenberg-Marquardt.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "train = contarm_model.train_cli:main",
            "evaluate = contarm_model.evaluate_cli:main",
            "narx_node = contarm_model.narx_node:main",
            "excitation_node = contarm_model.excitation_node:main",
            "oscillator = contarm_model.oscillator:main",
        ],
    },
)
