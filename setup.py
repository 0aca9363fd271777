"""Declares the optional C kernel of the flow core; everything else is in pyproject.toml.

If the compiler is missing or fails, the build warns and goes on: robotapp.flow then runs
its NumPy reference (FlowCore logs this once), so the robot still installs and runs.
"""
import warnings

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext


class OptionalBuildExt(build_ext):
    """build_ext that turns a compiler failure into a warning."""

    def run(self):
        try:
            super().run()
        except Exception as exc:  # distutils raises several unrelated types here
            self._warn(exc)

    def build_extension(self, ext):
        try:
            super().build_extension(ext)
        except Exception as exc:
            self._warn(exc)

    @staticmethod
    def _warn(exc):
        warnings.warn(f"robotapp.flow._flowcore was not built ({exc}); "
                      "the flow core will use its NumPy reference", stacklevel=1)


setup(
    ext_modules=[
        Extension(
            "robotapp.flow._flowcore",
            sources=["robotapp/flow/_flowcore.c"],
            extra_compile_args=["-O3", "-std=c99"],
            optional=True,
        )
    ],
    cmdclass={"build_ext": OptionalBuildExt},
)
