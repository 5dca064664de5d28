import math

import pytest

from identify.errors import RecordingError
from identify.units import G0, accepted_units, conversion, normalise_unit


@pytest.mark.parametrize("column, unit, quantity, factor", [
    ("time", "s", "time", 1.0),
    ("time", "ms", "time", 1e-3),
    ("force", "N", "force", 1.0),
    ("force", "kN", "force", 1e3),
    ("force", "KN", "force", 1e3),
    ("force", "mN", "force", 1e-3),
    ("force", "lbf", "force", 4.4482216152605),
    ("moment", "N*m", "moment", 1.0),
    ("moment", "N·m", "moment", 1.0),
    ("moment", "Nm", "moment", 1.0),
    ("moment", "N m", "moment", 1.0),
    ("moment", "kN*m", "moment", 1e3),
    ("moment", "N*mm", "moment", 1e-3),
    ("displacement", "m", "displacement", 1.0),
    ("displacement", "mm", "displacement", 1e-3),
    ("displacement", "um", "displacement", 1e-6),
    ("displacement", "µm", "displacement", 1e-6),   # micro sign U+00B5
    ("displacement", "μm", "displacement", 1e-6),   # Greek mu U+03BC
    ("displacement", "in", "displacement", 0.0254),
    ("angle", "rad", "angle", 1.0),
    ("angle", "mrad", "angle", 1e-3),
    ("angle", "deg", "angle", math.pi / 180),
    ("velocity", "m/s", "velocity", 1.0),
    ("velocity", "mm/s", "velocity", 1e-3),
    ("velocity", "in/s", "velocity", 0.0254),
    ("velocity", "rad/s", "angular_velocity", 1.0),
    ("velocity", "deg/s", "angular_velocity", math.pi / 180),
    ("acceleration", "m/s^2", "acceleration", 1.0),
    ("acceleration", "m/s²", "acceleration", 1.0),
    ("acceleration", "mm/s^2", "acceleration", 1e-3),
    ("acceleration", "g", "acceleration", 9.80665),
    ("acceleration", "rad/s^2", "angular_acceleration", 1.0),
    ("acceleration", "rad/s²", "angular_acceleration", 1.0),
    ("acceleration", "deg/s^2", "angular_acceleration", math.pi / 180),
    ("angular_velocity", "deg/s", "angular_velocity", math.pi / 180),
])
def test_conversion_to_si(column, unit, quantity, factor):
    c = conversion(column, unit)
    assert c.quantity == quantity
    assert c.factor == pytest.approx(factor, rel=1e-12)


def test_column_names_are_case_insensitive():
    assert conversion("Force", "kN").factor == 1e3
    assert conversion("ACCELERATION", "g").factor == G0


@pytest.mark.parametrize("column, unit", [
    ("force", "MN"),        # meganewton is not millinewton
    ("displacement", "M"),
    ("displacement", "MM"),
    ("time", "S"),
    ("force", "m"),         # a length is not a force
    ("displacement", "rad"),
    ("angular_velocity", "m/s"),
    ("force", ""),
])
def test_units_that_do_not_belong_are_refused_naming_column_unit_and_accepted(column, unit):
    with pytest.raises(RecordingError) as err:
        conversion(column, unit, source="rec.csv")
    msg = str(err.value)
    assert msg.startswith("rec.csv: ")
    assert repr(column) in msg and repr(unit) in msg
    for accepted in accepted_units(column):
        assert accepted in msg


def test_unknown_column_lists_the_columns():
    with pytest.raises(RecordingError, match="unknown column 'pressure'.*displacement"):
        conversion("pressure", "Pa", source="x.csv")


def test_normalise_unit_spellings():
    assert normalise_unit(" N . m ") == "N*m"
    assert normalise_unit("kNm") == "kN*m"
    assert normalise_unit("m/s2") == "m/s^2"
    assert normalise_unit("°") == "deg"
