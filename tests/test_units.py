"""tracegen.units: depth units by name or number, with one-line errors naming the input."""

import pytest

from tracegen.errors import InputError
from tracegen.units import depth_unit_m


@pytest.mark.parametrize(
    ("unit", "metres"), [("mm", 1e-3), ("0.1mm", 1e-4), (" M ", 1.0), ("cm", 1e-2), (0.001, 1e-3)]
)
def test_named_and_numeric_units(unit, metres):
    assert depth_unit_m(unit) == pytest.approx(metres)


@pytest.mark.parametrize(
    ("unit", "message"), [("furlong", "unknown depth unit 'furlong'"), (-1.0, "positive"), ("0", "positive")]
)
def test_bad_units_name_the_input(unit, message):
    with pytest.raises(InputError, match=message) as info:
        depth_unit_m(unit, where="depth.png")
    assert str(info.value).startswith("depth.png: ")
