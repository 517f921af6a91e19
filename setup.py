"""Install the repository's four rooms under one import namespace: ``tasks/`` installs as
``o3bench.tasks``, ``algorithms/`` as ``o3bench.algorithms``, ``bench/`` as ``o3bench.bench`` and
``leaderboard/`` as ``o3bench.leaderboard``, beside ``o3bench/`` itself (the public API), so the
wheel's only top-level import name is ``o3bench``. The behaviour-policy zoo is not in this wheel:
its weights install as data packages of their own (``tasks/zoo/packages/``). Everything else about
the distribution is in pyproject.toml."""

from setuptools import find_packages, setup

ROOMS = ("tasks", "algorithms", "bench", "leaderboard")

packages = ["o3bench"]
package_dir = {"o3bench": "o3bench"}
for room in ROOMS:
    package_dir[f"o3bench.{room}"] = room
    packages += [f"o3bench.{p}" for p in find_packages(include=[room, f"{room}.*"])]

setup(
    packages=packages,
    package_dir=package_dir,
    include_package_data=False,  # exactly the files below: a stale SOURCES.txt must not pull the zoo in
    package_data={
        "o3bench.tasks": ["bullet/assets/*.urdf", "mujoco/assets/*.xml", "parity/fixtures/*.json"],
        "o3bench.bench": ["suites/*.toml"],
    },
)
