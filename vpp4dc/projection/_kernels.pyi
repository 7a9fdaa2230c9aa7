"""Type stubs of the compiled loops (``_kernels.c``); see :mod:`vpp4dc.projection.projector`."""

from numpy.typing import NDArray

def winners(
    hy: NDArray, hx: NDArray, disparity: NDArray, weights: NDArray, weight_bytes: int, shared: int, patch_size: int,
    h: int, w: int, /,
) -> tuple[bytearray, bytearray]: ...
def render(
    py: NDArray, px: NDArray, pd: NDArray, pv: NDArray, channels: int, pad_left: int, wp: int, hp: int,
    splat: int, pad: int, occlusion: int, margin: float, fill: float,
    left: NDArray, right: NDArray, coverage: NDArray, left_mask: NDArray, occluded: NDArray, threads: int, /,
) -> None: ...
def gather_values(
    draws: NDArray, hint: NDArray, k: NDArray, n: int, per: int, channels: int, out: NDArray, threads: int, /,
) -> bool: ...
def adaptive_weights(
    grey: NDArray, y0: int, hy: NDArray, hx: NDArray, table: NDArray, patch_size: int, h: int, w: int, out: NDArray,
    threads: int, /,
) -> None: ...
def tap_pixels(
    image: NDArray, h: int, w: int, channels: int, hy: NDArray, hx: NDArray, patch_size: int, out: NDArray, /,
) -> None: ...
def tap_weights(
    grey: NDArray, hy: NDArray, hx: NDArray, table: NDArray, patch_size: int, h: int, w: int, out: NDArray, /,
) -> None: ...
def tap_positions(
    hy: NDArray, hx: NDArray, hd: NDArray, whint: NDArray, wk: NDArray, patch_size: int, py: NDArray, px: NDArray,
    pd: NDArray, threads: int, /,
) -> bool: ...
def padding_extreme(px: NDArray, pd: NDArray, mode: int, shift: int, /) -> float: ...
def luminance(rgb: NDArray, out: NDArray, rounded: int, threads: int, /) -> None: ...
