"""Maps the top-level folders onto one importable package, ``uarr`` (see ../shared/notes/layout.md).

``shared/`` becomes ``uarr.shared``, ``services/`` ``uarr.services`` and so on, so that nothing generic like
``shared`` lands at the top of site-packages. Everything else about the build is in pyproject.toml.
"""

from setuptools import find_packages, setup

TOP_LEVEL = ("shared", "services", "viewer", "deploy")
package_dir: dict[str, str] = {}
for top in TOP_LEVEL:
    for sub in [top, *(f"{top}.{p}" for p in find_packages(top))]:
        package_dir[f"uarr.{sub}"] = sub.replace(".", "/")

setup(packages=sorted(package_dir), package_dir=package_dir)
