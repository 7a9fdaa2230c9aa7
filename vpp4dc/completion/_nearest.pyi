"""Type stubs of the compiled nearest-valid-pixel transform (``_nearest.c``); see
:func:`vpp4dc.completion.baselines.nearest_valid_pixel`."""

from numpy.typing import NDArray

def nearest(valid: NDArray, out: NDArray, h: int, w: int, /) -> None: ...
