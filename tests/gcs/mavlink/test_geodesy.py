"""Local ENU <-> WGS84: sub-millimetre round trips over the mission area, altitude frames."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.mavlink.geodesy import AltitudeFrame, LocalFrame, to_e7

coord = st.floats(-5000, 5000, allow_nan=False)
height = st.floats(0, 600, allow_nan=False)
origin_lat = st.floats(-70, 70, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(coord, coord, height, origin_lat, st.floats(-179, 179))
def test_round_trip_is_sub_millimetre(e: float, n: float, u: float, lat0: float, lon0: float) -> None:
    frame = LocalFrame(lat0, lon0, 488.0)
    p = np.array([e, n, u])
    back = frame.to_local(frame.to_geodetic(p))
    assert np.linalg.norm(back - p) < 1e-3


def test_vectorised_round_trip_over_a_grid() -> None:
    frame = LocalFrame(47.397742, 8.545594, 488.0)
    g = np.stack(np.meshgrid(np.linspace(0, 1000, 11), np.linspace(0, 1000, 11), [0, 150, 300]), -1).reshape(-1, 3)
    assert np.abs(frame.to_local(frame.to_geodetic(g)) - g).max() < 1e-6


def test_north_is_latitude_and_east_is_longitude() -> None:
    frame = LocalFrame(47.0, 8.0, 400.0)
    north = frame.to_geodetic(np.array([0.0, 1000.0, 0.0]))
    east = frame.to_geodetic(np.array([1000.0, 0.0, 0.0]))
    assert north[0] > 47.0 and abs(north[1] - 8.0) < 1e-9
    assert east[1] > 8.0 and abs(east[0] - 47.0) < 1e-4
    assert abs((north[0] - 47.0) * 111_200 - 1000) < 10  # about 111.2 km per degree of latitude


def test_altitude_frames() -> None:
    frame = LocalFrame(47.0, 8.0, 400.0)
    assert frame.altitude(30.0, 5.0, AltitudeFrame.RELATIVE) == 25.0
    assert frame.altitude(30.0, 5.0, AltitudeFrame.AMSL) == 430.0
    assert AltitudeFrame.RELATIVE.mav_frame == 6 and AltitudeFrame.AMSL.mav_frame == 5


@given(st.floats(-89.9, 89.9))
def test_e7_quantisation_is_within_a_centimetre(lat: float) -> None:
    assert abs(to_e7(lat) / 1e7 - lat) * 111_320 <= 0.0057
