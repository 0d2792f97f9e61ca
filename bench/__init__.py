"""The benchmark and fault harnesses (docs/benchmarks.md): each module runs as `python bench/NAME.py`, and the
tests import the reusable parts as `bench.NAME` (an installed package: pyproject's [tool.setuptools.packages.find])."""
