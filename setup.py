"""t2m: online deformable stereo SLAM for robot-assisted surgery (Track2Map).

Install with `make setup` (it installs the CPU torch wheel first); the ranges
below are the ones verified on the project's machines (Python 3.11, 2026-12).
"""

from setuptools import find_packages, setup

setup(
    name="t2m",
    version="0.1.0",
    description="Online deformable stereo SLAM (Track2Map) for robot-assisted surgery",
    long_description=open("README.md", encoding="utf-8").read(),
    long_description_content_type="text/markdown",
    license="BSD-3-Clause",
    license_files=["LICENSE"],
    classifiers=[
        "License :: OSI Approved :: BSD License",
        "Programming Language :: Python :: 3",
        "Programming Language :: Python :: 3.10",
        "Programming Language :: Python :: 3.11",
        "Programming Language :: Python :: 3.12",
        "Operating System :: OS Independent",
        "Intended Audience :: Science/Research",
        "Topic :: Scientific/Engineering :: Image Processing",
        "Topic :: Scientific/Engineering :: Medical Science Apps.",
    ],
    python_requires=">=3.10",
    packages=find_packages(include=["t2m", "t2m.*"]),
    include_package_data=True,
    package_data={"t2m": ["py.typed", "configs/*.yaml", "mapping/rasterizer/csrc/*.cpp",
                          "mapping/rasterizer/csrc/*.h"]},
    install_requires=[
        # torch is installed first, pinned (see Makefile): a range that 2.13.0 satisfies adds nothing
        "torch>=2.13,<2.15",
        "numpy>=2.0,<2.5",
        "scipy>=1.13,<1.18",
        "open3d>=0.20,<0.21",
        "opencv-contrib-python-headless>=5.1,<5.2",
        "gtsam>=4.3,<4.4",
        "pycolmap>=4.2,<4.3",
        "PyYAML>=6.0,<7",
        "tqdm>=4.66,<5",
        "matplotlib>=3.8,<3.12",
        "ninja>=1.11,<2",  # torch.utils.cpp_extension builds the CPU rasterizer with it
    ],
    extras_require={
        "dev": [
            "pytest>=8,<10",
            "evo>=1.38,<1.39",  # independent ATE/RPE and trajectory cross-checks (GPL-3.0: tests only)
            "scikit-image>=0.26,<0.27",  # ships the Middlebury 2014 Motorcycle stereo pair
            "plyfile>=1.1,<2",  # independent reader of the 3DGS PLY in the tests (GPL-3.0+: tests only)
            "hypothesis>=6.100,<7",  # property-based fuzzing of the parsers (tests/test_fuzz_parsers.py)
            "ruff>=0.17,<0.18",  # lint and complexity limits (ruff.toml), run by `make test`
        ],
        # `t2m run --rerun`: the live view (t2m/viz/rerun.py; written against 0.41's API);
        # `t2m view` / `t2m run --view`: the web viewer (t2m/viz/viewer.py; viser 1.1's API);
        # playwright drives the system's Chromium in the browser tests (tests/viz/test_browser.py)
        "viz": ["rerun-sdk>=0.41,<0.42", "viser>=1.1,<1.2", "playwright>=1.65,<1.66"],
        # `t2m batch`: cells as Ray tasks, local or on a cluster (t2m/batch; written against 2.61's API);
        # [client] brings Ray Client for `--address ray://HOST:10001`
        "batch": ["ray[client]>=2.61,<2.62"],
    },
    entry_points={"console_scripts": ["t2m=t2m.cli.main:main"]},
)
