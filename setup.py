"""The live estimator's network pass in C (rig/estimator/_native.c), built at install.

Optional: without a compiler the install goes on and the estimator uses its numpy path, with
the same numbers. Everything else about the package is in pyproject.toml; the extension is
declared here because setuptools still calls ``[tool.setuptools.ext-modules]`` experimental and
says so on every install.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension("rig.estimator._native", ["rig/estimator/_native.c"], optional=True),
    ]
)
