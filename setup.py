"""The package layout: the folders common/ and services/ install as upaa.common and upaa.services.

Every package below them is found by find_packages, so a new subpackage cannot be left out of the
wheel; pyproject.toml holds everything else.
"""

from setuptools import find_packages, setup

ROOTS = {"upaa.common": "common", "upaa.services": "services"}
FOUND = find_packages(include=["common", "common.*", "services", "services.*"])

setup(
    packages=["upaa", *(f"upaa.{name}" for name in FOUND)],
    package_dir={"upaa": "upaa", **ROOTS},
)
