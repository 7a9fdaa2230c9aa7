"""Patterns and projection: what is painted at each hint (``pattern``) and how it is painted
coherently into the virtual pair (``projector``; ``reference_projector`` is the readable oracle
the fast projector is tested against; ``_kernels.c`` its compiled loops)."""
