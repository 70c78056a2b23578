"""The map frame on the earth: where its origin is (`MapOrigin`) and the conversion of map
coordinates (metres) to latitude / longitude (WGS 84 degrees) and back.

The map frame is a local tangent plane at the origin: y along the compass bearing `heading`
(0: y points to true north, x to the east), x 90 degrees clockwise from it. Metres become
degrees with the ellipsoid's radii of curvature at the origin's latitude (meridian and prime
vertical), so a point d metres away is off by about d^2 / (2 R): under 0.1 m within 1 km, under
0.5 m within 2.5 km, the scale of a site a team maps. The conversion is exact both ways
(`to_map(to_geo(p)) == p` up to floating point), so every member converts the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

WGS84_A = 6378137.0  # semi-major axis, m
WGS84_F = 1 / 298.257223563
WGS84_E2 = WGS84_F * (2 - WGS84_F)  # first eccentricity squared


class OriginError(ValueError):
    """An origin that is not a place on the earth (the message says why)."""


@dataclass(frozen=True)
class MapOrigin:
    """Where the map frame's origin is (degrees), and the bearing of its +y axis (degrees
    clockwise from true north)."""

    lat: float
    lon: float
    heading: float = 0.0

    def __post_init__(self) -> None:
        for name, value in (("latitude", self.lat), ("longitude", self.lon),
                            ("heading", self.heading)):  # fmt: skip
            if not math.isfinite(value):
                raise OriginError(f"the origin's {name} is not a number: {value!r}")
        if not -89.0 <= self.lat <= 89.0:  # a tangent plane at a pole is no map frame
            raise OriginError(f"latitude {self.lat} is outside -89..89 degrees")
        if not -180.0 <= self.lon <= 180.0:
            raise OriginError(f"longitude {self.lon} is outside -180..180 degrees")

    @classmethod
    def parse(cls, text: str) -> MapOrigin:
        """``LAT,LON[,HEADING]`` (decimal degrees), as ``--origin`` takes it."""
        parts = [part.strip() for part in text.split(",")]
        if len(parts) not in (2, 3) or not all(parts):
            raise OriginError(f"{text!r}: expected LAT,LON or LAT,LON,HEADING in degrees")
        try:
            numbers = [float(part) for part in parts]
        except ValueError:
            raise OriginError(f"{text!r}: LAT, LON and HEADING must be numbers") from None
        return cls(*numbers)

    def radii(self) -> tuple[float, float]:
        """Metres per radian of latitude (meridian) and of longitude (parallel) here."""
        phi = math.radians(self.lat)
        w = math.sqrt(1 - WGS84_E2 * math.sin(phi) ** 2)
        meridian = WGS84_A * (1 - WGS84_E2) / w**3
        parallel = WGS84_A / w * math.cos(phi)
        return meridian, parallel


def to_geo(origin: MapOrigin, x: float, y: float) -> tuple[float, float]:
    """(lat, lon) in degrees of the map point (x, y) in metres; longitude wrapped to
    -180..180."""
    theta = math.radians(origin.heading)
    north = y * math.cos(theta) - x * math.sin(theta)
    east = y * math.sin(theta) + x * math.cos(theta)
    meridian, parallel = origin.radii()
    lat = origin.lat + math.degrees(north / meridian)
    lon = origin.lon + math.degrees(east / parallel)
    return lat, (lon + 180.0) % 360.0 - 180.0


def to_map(origin: MapOrigin, lat: float, lon: float) -> tuple[float, float]:
    """The map point (x, y) in metres of (lat, lon) in degrees (the inverse of `to_geo`)."""
    meridian, parallel = origin.radii()
    dlon = (lon - origin.lon + 180.0) % 360.0 - 180.0  # the short way across the antimeridian
    north = math.radians(lat - origin.lat) * meridian
    east = math.radians(dlon) * parallel
    theta = math.radians(origin.heading)
    x = east * math.cos(theta) - north * math.sin(theta)
    y = east * math.sin(theta) + north * math.cos(theta)
    return x, y
