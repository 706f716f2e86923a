"""sfmdepth.geometry.contact: what the fitted motion cannot explain is no farther than the road
where it stands.

The truth is the pinhole geometry of a level camera above a flat road, written out here: a road
pixel's depth is ``h / r_y`` (``r = K⁻¹ (u, v, 1)``), and a box standing on the road at depth
``Z`` (its face towards the camera vertical) has depth ``Z`` on every pixel of its face; its foot
is the row where the road's depth is ``Z``."""

from __future__ import annotations

import numpy as np
import pytest

from sfmdepth.geometry import contact, ground

W, H = 208, 64
#: A level camera at 64x208 (KITTI's focal length scaled to this width; the horizon at row 28).
K = np.array([[120.0, 0.0, 104.0], [0.0, 120.0, 28.0], [0.0, 0.0, 1.0]])
CAM_HEIGHT = 1.65


def road() -> np.ndarray:
    """Depth of the flat road CAM_HEIGHT below the level camera; the sky (rows at and above the
    horizon) at 80."""
    ry = (np.arange(H, dtype=np.float64) - K[1, 2]) / K[1, 1]
    z = np.where(ry > 0, CAM_HEIGHT / np.where(ry > 0, ry, 1.0), 80.0)
    return np.repeat(np.minimum(z, 80.0)[:, None], W, axis=1).astype(np.float32)


def foot_row(depth_m: float) -> int:
    """The image row whose road depth is nearest ``depth_m`` (the box's foot)."""
    return int(round(K[1, 2] + K[1, 1] * CAM_HEIGHT / depth_m))


@pytest.fixture(scope="module")
def plane() -> ground.GroundFit:
    fit = ground.camera_height(road(), K)
    assert fit.found and abs(fit.height - CAM_HEIGHT) < 1e-3, fit
    return fit


def box_scene(depth_m: float, cols: slice, height_m: float) -> tuple[np.ndarray, np.ndarray, slice]:
    """(the true depth, the box's mask, its rows): a box of ``height_m`` standing on the road at
    ``depth_m`` in columns ``cols``."""
    true = road()
    foot = foot_row(depth_m)
    top = foot - int(round(K[1, 1] * height_m / depth_m))
    rows = slice(top, foot + 1)
    true[rows, cols] = depth_m
    mask = np.zeros((H, W), bool)
    mask[rows, cols] = True
    return true, mask, rows


def test_a_car_moving_with_the_camera_comes_back_to_its_foot(plane):
    # A 1.5 m car 10 m ahead that a net put 4x too far (its face has no parallax), and the fitted
    # motion cannot explain it. Each of its pixels gets the road's depth at its column's foot row,
    # z_g(foot) = h / r_y(foot): 10 m to the foot row's rounding (half a row at 10 m: 4 %).
    true, mask, rows = box_scene(10.0, slice(120, 150), 1.5)
    net = true.copy()
    net[mask] *= 4.0
    bounded, share = contact.bound_by_contact(net, K, plane, mask)
    foot = rows.stop - 1
    z_foot = CAM_HEIGHT / ((foot - K[1, 2]) / K[1, 1])
    np.testing.assert_allclose(bounded[mask], z_foot, rtol=1e-3)
    assert abs(z_foot - 10.0) / 10.0 < 0.04
    np.testing.assert_array_equal(bounded[~mask], net[~mask])  # nothing else is touched
    assert share == pytest.approx(mask.sum() / mask.size)
    # Scale-free: depth x 3 with its plane x 3 gives the bound x 3.
    fit3 = ground.camera_height(net * 3.0, K)
    bounded3, share3 = contact.bound_by_contact(net * 3.0, K, fit3, mask)
    np.testing.assert_allclose(bounded3, bounded * 3.0, rtol=1e-3)
    assert share3 == share


def test_it_is_a_bound_not_a_fill(plane):
    # Unexplained pixels already nearer than their foot's road (a near post wrongly flagged, or a
    # car the net got right) keep their depth.
    true, mask, _ = box_scene(10.0, slice(120, 150), 1.5)
    near = true.copy()
    near[mask] = 6.0
    bounded, share = contact.bound_by_contact(near, K, plane, mask)
    np.testing.assert_array_equal(bounded, near)
    assert share == 0.0


def test_gaps_in_a_run_are_closed_up_to_the_share_and_not_beyond(plane):
    # A car's uniform panel is explained by any depth, so its mask has holes. A 1.8 m car at 8 m
    # (foot row 53, top row 26). A hole of 3 rows (the closing fills up to 8 rows at H = 64)
    # is closed and bounded with the rest: the whole car takes its foot's depth. A hole of 12 rows
    # is not: the part above it (rows 26-32) takes its own foot, row 32, whose road is farther.
    true, mask, rows = box_scene(8.0, slice(40, 60), 1.8)
    foot = rows.stop - 1
    assert (rows.start, foot) == (26, 53)
    net = true.copy()
    net[mask] = 60.0
    z_foot = CAM_HEIGHT / ((foot - K[1, 2]) / K[1, 1])
    small = mask.copy()
    small[foot - 8 : foot - 5, 40:60] = False
    bounded, _ = contact.bound_by_contact(net, K, plane, small)
    np.testing.assert_allclose(bounded[mask], z_foot, rtol=1e-3)
    big = mask.copy()
    big[foot - 20 : foot - 8, 40:60] = False
    bounded, _ = contact.bound_by_contact(net, K, plane, big)
    upper_foot = foot - 21
    z_upper = CAM_HEIGHT / ((upper_foot - K[1, 2]) / K[1, 1])  # 49.5 m
    np.testing.assert_allclose(bounded[rows.start : upper_foot + 1, 40:60], z_upper, rtol=1e-3)
    assert (bounded[upper_foot + 1 : foot - 8, 40:60] == 60.0).all()  # the open hole: not flagged
    np.testing.assert_allclose(bounded[foot - 8 : foot + 1, 40:60], z_foot, rtol=1e-3)


def test_nothing_above_the_tallest_vehicle_and_nothing_above_the_horizon(plane):
    # A pixel (foot - n) rows above its foot is n · z_foot / f_y above the road, and z_foot =
    # h · f_y / (foot - c_y), so the reach of 2.5 camera heights is 2.5 · (foot - c_y) rows, at any
    # scale. A run from the foot at 22 m (row 37, 9 rows below the horizon) up to the top of the
    # image is bounded over 22 rows (22.5 rounded down) above its foot and no higher.
    true = road()
    foot = foot_row(22.0)
    assert foot == 37
    mask = np.zeros((H, W), bool)
    mask[: foot + 1, 100:110] = True
    net = true.copy()
    net[mask] = 70.0
    bounded, _ = contact.bound_by_contact(net, K, plane, mask)
    lowered = (bounded[:, 100] != net[:, 100]).nonzero()[0]
    assert lowered.max() == foot and foot - lowered.min() == 22
    # A run whose foot is at or above the horizon stands on no road: left as it is.
    sky = np.zeros((H, W), bool)
    sky[5:20, 10:30] = True
    bounded, share = contact.bound_by_contact(true, K, plane, sky)
    np.testing.assert_array_equal(bounded, true)
    assert share == 0.0


def test_close_columns_and_foot_rows_by_hand():
    m = np.zeros((10, 2), bool)
    m[[1, 2, 5, 9], 0] = True  # gaps of 2 rows (3-4) and 3 rows (6-8); rows 0 and 9 are ends
    np.testing.assert_array_equal(contact.close_columns(m, 0), m)
    np.testing.assert_array_equal(contact.close_columns(m, 1), m)
    closed = contact.close_columns(m, 2)  # the 2-row gap filled, the 3-row gap kept whole
    np.testing.assert_array_equal(closed[:, 0].nonzero()[0], [1, 2, 3, 4, 5, 9])
    np.testing.assert_array_equal(contact.close_columns(m, 3)[:, 0].nonzero()[0], [1, 2, 3, 4, 5, 6, 7, 8, 9])
    assert not closed[:, 1].any()
    np.testing.assert_array_equal(contact.foot_rows(closed)[:, 0], [-1, 5, 5, 5, 5, 5, -1, -1, -1, 9])


def test_bad_input_is_refused_by_name(plane):
    with pytest.raises(ValueError, match=r"unexplained mask is \(64, 200\), the depth \(64, 208\)"):
        contact.bound_by_contact(road(), K, plane, np.zeros((64, 200), bool))
    with pytest.raises(ValueError, match="the ground was not found"):
        contact.bound_by_contact(road(), K, ground.camera_height(np.full((H, W), 7.5, np.float32), K),
                                 np.zeros((H, W), bool))  # fmt: skip
    with pytest.raises(ValueError, match="gap_rows must be >= 0"):
        contact.close_columns(np.zeros((4, 4), bool), -1)
