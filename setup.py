"""Build of dmpkit's optional compiled kernels; everything else is in pyproject.toml.

The extensions are optional: without a C compiler dmpkit installs and runs the plain-Python
twins of the same kernels (a module whose extension was not built imports as None in its
caller, e.g. ``dmpkit.couplings._kernels``; docs/architecture.md, "Compiled kernels"). Build
through pip (``pip install -e .``), not ``python setup.py``, which older setuptools refuse
for the project table of pyproject.toml.
"""

import sys

from setuptools import Extension, setup

# the kernels repeat the Python code's floating-point operations one for one: no fused
# multiply-adds, which the Python code does not make either
flags = [] if sys.platform == "win32" else ["-O2", "-ffp-contract=off"]


def kernel(name, source, *headers):
    """One optional extension: ``source`` and the headers it includes (a change rebuilds)."""
    return Extension(
        name,
        [source],
        depends=[f"src/dmpkit/{h}" for h in headers],
        extra_compile_args=flags,
        optional=True,
    )


setup(
    ext_modules=[
        kernel("dmpkit._kernels", "src/dmpkit/_kernels.c"),
        kernel("dmpkit._spd_kernel", "src/dmpkit/_spd_kernel.c", "_buffers.h", "_jacobi.h"),
        kernel(
            "dmpkit._rotation_kernel",
            "src/dmpkit/_rotation_kernel.c",
            "_buffers.h",
            "_quaternion.h",
        ),
        kernel(
            "dmpkit.robot._wdls_kernel",
            "src/dmpkit/robot/_wdls_kernel.c",
            "_buffers.h",
            "_jacobi.h",
            "_quaternion.h",
        ),
    ]
)
