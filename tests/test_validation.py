"""vpp4dc.validation.round_up: the one rounding of a size up to a multiple (padding of pairs and frames)."""

from __future__ import annotations

import pytest

from vpp4dc.errors import InputError
from vpp4dc.validation import round_up


@pytest.mark.parametrize(("value", "divisor", "expected"), [
    (0, 8, 0), (1, 8, 8), (8, 8, 8), (9, 8, 16), (741, 32, 768), (352, 32, 352), (5, 1, 5), (-3, 4, 0),
])
def test_round_up_gives_the_smallest_multiple_not_below_the_value(value, divisor, expected):
    assert round_up(value, divisor) == expected


def test_round_up_is_exact_for_sizes_beyond_float_precision():
    big = 2**60 + 1
    assert round_up(big, 3) == big + (-big) % 3 and round_up(big, 3) % 3 == 0


@pytest.mark.parametrize("divisor", [0, -8])
def test_round_up_refuses_a_divisor_below_one(divisor):
    with pytest.raises(InputError, match="divisor"):
        round_up(10, divisor)


def test_fitting_batch_is_the_largest_chunk_that_fits(monkeypatch: pytest.MonkeyPatch) -> None:
    import vpp4dc.validation as validation

    def per_item(k: int) -> int:
        return 100 + 10 * k  # bytes: a fixed part and 10 per item

    monkeypatch.setattr(validation, "available_memory", lambda: 175)
    assert validation.fitting_batch(per_item, 20) == 7  # 170 fits, 180 does not
    assert validation.fitting_batch(per_item, 5) == 5  # everything fits
    monkeypatch.setattr(validation, "available_memory", lambda: 50)
    assert validation.fitting_batch(per_item, 20) == 1  # not even one: check_memory says so
    monkeypatch.setattr(validation, "available_memory", lambda: None)
    assert validation.fitting_batch(per_item, 20) == 20  # unknown memory: as asked
