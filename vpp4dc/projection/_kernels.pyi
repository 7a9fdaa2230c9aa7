"""Type stubs of the compiled loops (``_kernels.c``); see :mod:`vpp4dc.projection.projector`."""

from numpy.typing import NDArray

def winners(
    hy: NDArray, hx: NDArray, rank: NDArray, weights: NDArray, weight_bytes: int, shared: int, patch_size: int,
    h: int, w: int, out_hint: NDArray, out_k: NDArray, /,
) -> int: ...
def splat(
    py: NDArray, px: NDArray, pd: NDArray, pv: NDArray, whint: NDArray, n_hints: int, channels: int, pad_left: int,
    wp: int, hp: int, splat: int, pad: int, occlusion: int, margin: float, fill: float,
    left: NDArray, right: NDArray, coverage: NDArray, left_mask: NDArray, occluded: NDArray, /,
) -> None: ...
