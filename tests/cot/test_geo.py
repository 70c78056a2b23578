"""The map frame on the earth: conversions both ways, their accuracy, the origin's parsing."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from wm_cot.geo import MapOrigin, OriginError, to_geo, to_map

EARTH_MEAN_R = 6371008.8

origins = st.builds(
    MapOrigin,
    lat=st.floats(-80, 80),
    lon=st.floats(-180, 180),
    heading=st.floats(-360, 360),
)
near = st.floats(-2500, 2500)


def haversine_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    p1, p2 = math.radians(lat1), math.radians(lat2)
    dp, dl = p2 - p1, math.radians(lon2 - lon1)
    a = math.sin(dp / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * EARTH_MEAN_R * math.asin(math.sqrt(a))


@given(origins, near, near)
def test_a_map_point_comes_back_from_the_earth_where_it_was(
    origin: MapOrigin, x: float, y: float
) -> None:
    lat, lon = to_geo(origin, x, y)
    assert -180.0 <= lon <= 180.0
    bx, by = to_map(origin, lat, lon)
    assert math.hypot(bx - x, by - y) < 1e-6


@given(origins, st.floats(0, 2000), st.floats(0, 360))
def test_distances_on_the_earth_are_the_map_distances_within_half_a_metre(
    origin: MapOrigin, distance: float, bearing: float
) -> None:
    x = distance * math.sin(math.radians(bearing))
    y = distance * math.cos(math.radians(bearing))
    lat, lon = to_geo(origin, x, y)
    # the mean-radius sphere is itself off the ellipsoid by up to 0.5 %: compare within that
    assert haversine_m(origin.lat, origin.lon, lat, lon) == pytest.approx(
        distance, rel=0.006, abs=0.5
    )


def test_heading_is_the_bearing_of_the_map_y_axis() -> None:
    north_up = MapOrigin(48.0, 11.0)
    lat, lon = to_geo(north_up, 0.0, 100.0)  # y: north
    assert lat > 48.0 and lon == pytest.approx(11.0)
    lat, lon = to_geo(north_up, 100.0, 0.0)  # x: east
    assert lon > 11.0 and lat == pytest.approx(48.0)
    east_up = MapOrigin(48.0, 11.0, 90.0)
    lat, lon = to_geo(east_up, 0.0, 100.0)  # y: east
    assert lon > 11.0 and lat == pytest.approx(48.0)
    lat, lon = to_geo(east_up, 100.0, 0.0)  # x: 90 degrees clockwise of east, south
    assert lat < 48.0 and lon == pytest.approx(11.0)


def test_a_point_across_the_antimeridian_converts_the_short_way() -> None:
    origin = MapOrigin(0.0, 179.9999)
    lat, lon = to_geo(origin, 100.0, 0.0)
    assert lon < 0  # wrapped to -179.99...
    x, y = to_map(origin, lat, lon)
    assert (x, y) == pytest.approx((100.0, 0.0), abs=1e-6)


def test_an_origin_is_parsed_from_lat_lon_and_heading() -> None:
    assert MapOrigin.parse("48.1, 11.5") == MapOrigin(48.1, 11.5, 0.0)
    assert MapOrigin.parse("-33.9,18.4,270") == MapOrigin(-33.9, 18.4, 270.0)


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("48.1", "expected LAT,LON"),
        ("48.1,11.5,0,1", "expected LAT,LON"),
        ("north,11", "must be numbers"),
        ("95,11", "latitude 95.0 is outside"),
        ("48,200", "longitude 200.0 is outside"),
        ("nan,11", "not a number"),
        ("48,,1", "expected LAT,LON"),
    ],
)
def test_a_bad_origin_is_refused_with_the_reason(text: str, says: str) -> None:
    with pytest.raises(OriginError, match=says):
        MapOrigin.parse(text)
