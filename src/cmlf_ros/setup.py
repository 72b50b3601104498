"""ament_python package cmlf_ros: executables install into lib/cmlf_ros (what `ros2 run` looks for)."""
import os
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "cmlf_ros"
HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent


def tree(src: Path, dest: str) -> list[tuple[str, list[str]]]:
    """data_files entries installing every file below `src` into share/cmlf_ros/`dest`."""
    out: dict[str, list[str]] = {}
    if src.is_dir():
        for f in sorted(src.rglob("*")):
            if f.is_file() and "__pycache__" not in f.parts:
                rel = f.parent.relative_to(src)
                # colcon wants data_files relative to the package directory
                out.setdefault(str(Path("share", PACKAGE, dest, rel)), []).append(os.path.relpath(f, HERE))
    return list(out.items())


# One line per executable, added with the issue that implements it.
EXECUTABLES: list[str] = [
    "superquadric_node = cmlf_ros.nodes.launch:superquadric_node",
    "mask_projector_node = cmlf_ros.nodes.launch:mask_projector_node",
    "tactile_restructurer_node = cmlf_ros.nodes.launch:tactile_restructurer_node",
    "replay = cmlf_ros.tools.replay:main",
    "record = cmlf_ros.nodes.record_node:main",
    "pipeline = cmlf_ros.tools.pipeline:main",
    "build_dataset = cmlf_ros.training.build_dataset:main",
    "train = cmlf_ros.training.trainer:main",
    "evaluate = cmlf_ros.training.evaluate:main",
    "filter_node = cmlf_ros.nodes.launch:filter_node",
    "belief_report = cmlf_ros.tools.belief_report:main",
    "infer_bag = cmlf_ros.tools.infer_bag:main",
    "simulate = cmlf_ros.tools.simulate:main",
    "watch = cmlf_ros.nodes.watch_node:main",
]

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
        *tree(HERE / "config", "config"),
        *tree(REPO / "models", "models"),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="cmlf developers",
    maintainer_email="cmlf-dev@example.com",
    description="Cross-Modal Latent Filter for visuo-tactile object property estimation",
    license="Apache-2.0",
    entry_points={"console_scripts": EXECUTABLES},
)
