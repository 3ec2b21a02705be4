"""The optional C kernels (fmus/hfv_plant/_rk4.c: the plant's RK4; fmus/gndsc_controller/_arrays.c:
the controller's array steps and indirect laws; fmus/velocity_pid/_pid.c: the PID's step;
cosim/_fmicall.c: the master's FMI calls of a step); everything else is in pyproject.toml.

Each kernel repeats the Python code's floating-point operations in their order, so it must be built
without fused multiply-add or other rewrites: -ffp-contract=off -fno-builtin (GCC, Clang). A build
that fails (no C compiler) is skipped: the Python code then runs, same results.
"""
from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

STRICT_FP = ["-std=c99", "-ffp-contract=off", "-fno-builtin", "-fno-fast-math"]


class StrictFpBuildExt(build_ext):
    def build_extensions(self):
        if self.compiler.compiler_type == "msvc":
            for ext in self.extensions:
                ext.extra_compile_args = ["/fp:strict"]
        super().build_extensions()


setup(
    ext_modules=[Extension("fmus.hfv_plant._rk4", ["fmus/hfv_plant/_rk4.c"], py_limited_api=True,
                           optional=True, extra_compile_args=STRICT_FP),
                 Extension("fmus.gndsc_controller._arrays", ["fmus/gndsc_controller/_arrays.c"],
                           py_limited_api=True, optional=True, extra_compile_args=STRICT_FP),
                 Extension("fmus.velocity_pid._pid", ["fmus/velocity_pid/_pid.c"], py_limited_api=True,
                           optional=True, extra_compile_args=STRICT_FP),
                 Extension("cosim._fmicall", ["cosim/_fmicall.c"], py_limited_api=True, optional=True,
                           extra_compile_args=["-std=c99"])],
    cmdclass={"build_ext": StrictFpBuildExt},
    options={"bdist_wheel": {"py_limited_api": "cp310"}},  # one wheel for CPython 3.10 and newer
)
