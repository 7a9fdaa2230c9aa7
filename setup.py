"""Build the optional compiled loops (vpp4dc/projection/_kernels.c, vpp4dc/completion/_nearest.c); everything else
is in pyproject.toml.

Without a C compiler the extension is skipped (optional=True) and the projector uses its numpy
implementation, which gives the same results.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "vpp4dc.projection._kernels",
            sources=["vpp4dc/projection/_kernels.c"],
            # no fused multiply-add: the results must equal the numpy implementation bit for bit;
            # no memset calls for the few doubles of a column's accumulators (costs more than the stores);
            # functions on 64-byte boundaries (the blank-plane store loop ran 35% slower at some offsets);
            # POSIX threads for render's bands of rows
            extra_compile_args=["-O3", "-ffp-contract=off", "-fno-fast-math", "-fno-tree-loop-distribute-patterns",
                                "-falign-functions=64", "-pthread"],
            extra_link_args=["-pthread"],
            optional=True,
        ),
        # exact nearest-valid-pixel transform of nearest_interpolation (numpy fallback in baselines.py)
        Extension("vpp4dc.completion._nearest", sources=["vpp4dc/completion/_nearest.c"],
                  extra_compile_args=["-O3"], optional=True),
    ]
)
