"""GeodeticOrigin (onboard.links.mavlink.frames): flat-earth maths, axes, round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.links.mavlink.frames import EARTH_RADIUS_M, FrameError, GeodeticOrigin
from onboard.links.mavlink.streams import TelemetryBuilder

ZURICH = GeodeticOrigin(47.397742, 8.545594, 488.0)
RNG = np.random.default_rng(7)


def test_origin_maps_to_itself():
    assert ZURICH.to_global([0.0, 0.0, 0.0]) == (473977420, 85455940, 488000)
    assert ZURICH.to_local(47.397742, 8.545594, 488.0) == pytest.approx([0.0, 0.0, 0.0])


def test_axes_north_west_up():
    d_lat = math.degrees(100.0 / EARTH_RADIUS_M) * 1e7
    d_lon = d_lat / math.cos(math.radians(ZURICH.lat_deg))
    lat0, lon0, alt0 = ZURICH.to_global([0.0, 0.0, 0.0])
    lat, lon, alt = ZURICH.to_global([100.0, 0.0, 0.0])          # world +x = north
    assert lat - lat0 == pytest.approx(d_lat, abs=1) and lon == lon0 and alt == alt0
    lat, lon, _ = ZURICH.to_global([0.0, 100.0, 0.0])            # world +y = west
    assert lon - lon0 == pytest.approx(-d_lon, abs=1) and lat == lat0
    assert ZURICH.to_global([0.0, 0.0, 2.5])[2] == 490500        # world +z = up
    # inverse: 1e-4 deg north, east, 10 m higher
    p = ZURICH.to_local(ZURICH.lat_deg + 1e-4, ZURICH.lon_deg, 488.0)
    assert p[0] == pytest.approx(math.radians(1e-4) * EARTH_RADIUS_M) and p[1:] == pytest.approx(0)
    p = ZURICH.to_local(ZURICH.lat_deg, ZURICH.lon_deg + 1e-4, 498.0)
    assert p[1] < 0 and p[0] == pytest.approx(0) and p[2] == pytest.approx(10.0)


@pytest.mark.parametrize("origin", [ZURICH, GeodeticOrigin(-33.9, 151.2, 5.0),
                                    GeodeticOrigin(0.0, 179.9995, 0.0),
                                    GeodeticOrigin(70.0, -179.9999, 1000.0)])
def test_round_trip(origin):
    for p in RNG.uniform(-500.0, 500.0, size=(200, 3)):
        lat_e7, lon_e7, alt_mm = origin.to_global(p)
        back = origin.to_local(lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3)
        # 1e-7 deg is 1.1 cm of latitude; rounding is half of that, lon scaled by cos(lat)
        assert back[0] == pytest.approx(p[0], abs=0.006)
        assert back[1] == pytest.approx(p[1], abs=0.006)
        assert back[2] == pytest.approx(p[2], abs=0.0006)
        assert origin.to_global(back) == (lat_e7, lon_e7, alt_mm)


def test_antimeridian_wraps():
    o = GeodeticOrigin(0.0, 179.9999, 0.0)
    lat, lon, _ = o.to_global([0.0, -100.0, 0.0])               # 100 m east crosses ±180
    assert -1800000000 <= lon < -1799990000
    assert o.to_local(0.0, lon * 1e-7, 0.0)[1] == pytest.approx(-100.0, abs=0.02)


def test_bad_origin_and_input():
    for bad in ((math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (89.5, 0.0, 0.0)):
        with pytest.raises(FrameError):
            GeodeticOrigin(*bad)
    with pytest.raises(FrameError):
        ZURICH.to_local(math.nan, 8.5, 488.0)
    with pytest.raises(FrameError):
        ZURICH.to_local(91.0, 8.5, 488.0)
    with pytest.raises(FrameError):
        ZURICH.to_global([0.0, math.nan, 0.0])


def test_builder_uses_origin():
    tb = TelemetryBuilder(1, origin_lat_deg=ZURICH.lat_deg, origin_lon_deg=ZURICH.lon_deg,
                          origin_alt_m=ZURICH.alt_m)
    assert tb.origin == ZURICH
    p = [12.0, -3.0, 1.5]
    assert tb.geodetic(p) == ZURICH.to_global(p)
    tb2 = TelemetryBuilder(2, origin=ZURICH)
    assert tb2.origin is ZURICH and tb2.origin_alt_m == 488.0
    with pytest.raises(ValueError):
        TelemetryBuilder(1, origin=ZURICH, origin_lat_deg=1.0)
    with pytest.raises(ValueError):
        TelemetryBuilder(1)
