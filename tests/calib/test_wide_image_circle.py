"""The image circle of a circular fisheye from its frames (``calib/image_circle.py``): found where
the lens lights the sensor, and not found where nothing is dark (a full-frame fisheye, a
pinhole camera's frames), so that only a circular lens's figures are bounded by it."""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.calib.compare import PixelGrid
from rigcal.calib.image_circle import ImageCircle, inside_image_circle, lit_disc
from rigcal.calib.targets import load_target
from rigcal.drivers.sim.render import RayTable, render
from rigcal.drivers.sim.wide_lens import RIM_FRACTION, WIDE_TARGET, board_scene, wide_lens, with_field_stop

SIZE = (240, 240)


def frames(rim: str, fov_deg: float, n: int = 4) -> tuple[list[np.ndarray], object]:
    lens = wide_lens("kannala-brandt", SIZE, fov_deg, rim=rim)
    target = load_target(WIDE_TARGET)
    scene = board_scene(lens, target.size_m(), n, np.random.default_rng(5), fov_deg=fov_deg)
    rays = RayTable.for_model(with_field_stop(lens, fov_deg), supersample=1, method="unproject")
    tex = target.texture(px_per_m=1500.0)
    out = [render(rays, T, tex, blur_sigma_px=0.6, noise_sigma=2.0, rng=k) for k, T in enumerate(scene.T_cam_board)]
    return out, lens


def test_a_circular_fisheye_lights_a_disc_centred_on_its_principal_point():
    imgs, lens = frames("circle", 200.0)
    circle = lit_disc(imgs)
    assert circle is not None
    # the rim: the 100° rays, RIM_FRACTION of half the side from the principal point; the field
    # stop's blurred edge moves the lit boundary by well under a pixel
    assert circle.radius_px == pytest.approx(RIM_FRACTION * SIZE[0] / 2, abs=1.0)
    assert np.hypot(circle.cx - lens.param("cx"), circle.cy - lens.param("cy")) < 0.5


def test_a_full_frame_fisheye_and_a_uniform_scene_have_no_image_circle():
    imgs, _ = frames("diagonal", 220.0)
    assert lit_disc(imgs) is None
    assert lit_disc([np.full((120, 160), 96, np.uint8)]) is None
    assert lit_disc([]) is None


def test_a_calibration_without_a_circle_is_judged_over_the_whole_image():
    class Bare:
        extra: dict = {}

    grid = PixelGrid.over((64, 48), 8.0)
    assert inside_image_circle(Bare(), "cam0", grid).all()
    Bare.extra = {"image_circle": {"cam0": ImageCircle(31.5, 23.5, 20.0).to_dict()}}
    inside = inside_image_circle(Bare(), "cam0", grid)
    assert not inside[0, 0] and inside[grid.shape[0] // 2, grid.shape[1] // 2]
