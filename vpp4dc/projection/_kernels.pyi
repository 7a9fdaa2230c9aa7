"""Type stubs of the compiled loops (``_kernels.c``); see :mod:`vpp4dc.projection.projector`."""

from numpy.typing import NDArray

def winners(
    hy: NDArray, hx: NDArray, disparity: NDArray, weights: NDArray, weight_bytes: int, shared: int, patch_size: int,
    h: int, w: int, /,
) -> tuple[bytearray, bytearray]: ...
def render(
    py: NDArray, px: NDArray, pd: NDArray, pv: NDArray, channels: int, pad_left: int, wp: int, hp: int,
    splat: int, pad: int, occlusion: int, margin: float, fill: float,
    left: NDArray, right: NDArray, coverage: NDArray, left_mask: NDArray, occluded: NDArray, /,
) -> None: ...
