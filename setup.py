"""Build the optional compiled projector loops (vpp4dc/projection/_kernels.c); everything else is in pyproject.toml.

Without a C compiler the extension is skipped (optional=True) and the projector uses its numpy
implementation, which gives the same results.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "vpp4dc.projection._kernels",
            sources=["vpp4dc/projection/_kernels.c"],
            # no fused multiply-add: the results must equal the numpy implementation bit for bit
            extra_compile_args=["-O3", "-ffp-contract=off", "-fno-fast-math"],
            optional=True,
        )
    ]
)
