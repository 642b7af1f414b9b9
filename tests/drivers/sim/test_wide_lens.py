"""The simulated 190–220° lenses and their board scenes: the rim where it is promised, boards seen
whole with corners past 90°, and rendered frames whose corners are where the lens puts them."""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.calib.detect import detect
from rigcal.calib.geometry import transform_points
from rigcal.calib.targets import load_target
from rigcal.drivers.sim.render import RayTable, render
from rigcal.drivers.sim.wide_lens import RIM_FRACTION, SHAPES, board_scene, visible, wide_lens, with_field_stop

TARGET = "chessboard:10x7:0.030"


@pytest.mark.parametrize("fov", [190.0, 200.0, 220.0])
@pytest.mark.parametrize("kind", sorted(SHAPES))
def test_the_ray_at_half_the_field_of_view_lands_on_the_rim(kind, fov):
    half = np.radians(fov / 2)
    # along x, where the rim is set (omnidir's tangential terms move a point off its radius)
    ray = np.array([[np.sin(half), 0.0, np.cos(half)]])
    for rim, radius in (("circle", RIM_FRACTION * 320.0), ("diagonal", np.hypot(640, 480) / 2)):
        lens = wide_lens(kind, (640, 480) if rim == "diagonal" else (640, 640), fov, rim=rim, aspect=1.0)
        q = lens.project(ray)[0]
        assert q[0] - lens.param("cx") == pytest.approx(radius, rel=1e-9)


def test_boards_held_whole_reach_past_90_degrees():
    lens = wide_lens("double-sphere")
    target = load_target(TARGET)
    P = target.corners()[1]
    scene = board_scene(lens, target.size_m(), 16, np.random.default_rng(0), reach=0.95, whole=P)
    worst = 0.0
    for T in scene.T_cam_board:
        assert visible(lens, T, P, 200.0).all()
        p = transform_points(T, P)
        worst = max(worst, float(np.degrees(np.arccos(p[:, 2] / np.linalg.norm(p, axis=1))).max()))
    assert worst > 90.0


def test_a_rendered_frame_puts_the_corners_where_the_lens_projects_them():
    """One frame through a circular 200° Kannala–Brandt lens, the board 80° off axis: the
    detector's corners lie within 0.1 px (median) of the lens's projection, and outside the image
    circle the frame is black."""
    lens = wide_lens("kannala-brandt", (480, 480))
    target = load_target(TARGET)
    P = target.corners()[1]
    scene = board_scene(lens, target.size_m(), 12, np.random.default_rng(3), reach=0.95, whole=P)
    k = int(np.argmax(scene.off_axis_rad))
    assert np.degrees(scene.off_axis_rad[k]) > 75.0
    rays = RayTable.for_model(with_field_stop(lens, 200.0), supersample=2, method="unproject")
    img = render(rays, scene.T_cam_board[k], target.texture(px_per_m=3000.0), blur_sigma_px=0.6,
                 noise_sigma=2.0, rng=1)
    det = detect(target, img)
    assert len(det) == len(P)
    err = np.linalg.norm(det.q - lens.project(transform_points(scene.T_cam_board[k], det.p_board)), axis=1)
    assert np.median(err) < 0.1
    # past the rim no light: the image corners hold the read noise alone (σ 2 grey levels)
    assert img[:20, :20].mean() < 2.0 and img[-20:, -20:].mean() < 2.0
