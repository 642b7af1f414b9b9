"""``sim:`` device specs: one shared world for cameras and stages opened apart, strict options."""

from __future__ import annotations

import numpy as np
import pytest

from rigcal.drivers.errors import DeviceSpecError, DeviceTimeoutError
from rigcal.drivers.protocols import Camera, Stage
from rigcal.drivers.sim import devices
from rigcal.drivers.sim.stereo_head import SimCamera, SimStereoHead
from rigcal.drivers.sim.world import turntable_stereo_world
from rigcal.drivers.specs import open_camera, open_stage


@pytest.fixture
def small_world():
    w = turntable_stereo_world(image_size=(320, 200))
    devices.set_world(w)
    yield w
    devices.set_world(None)


def test_camera_and_stage_share_the_current_world(small_world):
    cam = open_camera("sim:stereo?noise=0")
    stage = open_stage("sim:turntable")
    assert isinstance(cam, SimStereoHead) and isinstance(cam, Camera) and isinstance(stage, Stage)
    assert cam.world is small_world and stage is small_world.stage
    assert devices.current_world() is small_world
    cam.open()
    stage.open()
    stage.move_to(A=25)
    fs = cam.grab()
    assert fs.meta["A_true_deg"] == 25
    assert np.array_equal(fs.frames["left"].image, small_world.render("cam0", A_deg=25, options=cam.render_options))
    assert not np.array_equal(fs.frames["left"].image, small_world.render("cam0", A_deg=0, options=cam.render_options))
    stage.home()


def test_options_apply_to_the_device(small_world):
    cam = open_camera("sim:stereo?fail_after=1&noise=0&blur=0&supersample=1")
    assert cam.fail_after == 1
    ro = cam.render_options
    assert (ro.noise_sigma, ro.blur_sigma_px, ro.supersample) == (0.0, 0.0, 1)
    cam.open()
    cam.grab()
    with pytest.raises(DeviceTimeoutError):
        cam.grab(timeout_s=0.1)
    mono = open_camera("sim:mono", camera="cam1")  # keyword options count as spec options
    assert isinstance(mono, SimCamera) and mono.streams == {"image": "cam1"}
    stage = open_stage("sim:turntable?step_error_deg=0.25&time_scale=0&speed_deg_s=45")
    assert stage.step_error["A"] == 0.25 and stage.time_scale == 0 and stage.move_duration(A=90) == pytest.approx(
        90 / 45 + 45 / 60
    )
    stage.step_error["A"] = 0.0


def test_world_options_build_a_new_current_world(small_world):
    cam = open_camera("sim:stereo?model=pinhole&seed=3")
    assert cam.world is not small_world and cam.world.seed == 3
    # A later plain spec gets that world, and the same model/seed again reuses it.
    assert open_stage("sim:turntable") is cam.world.stage
    assert open_camera("sim:stereo?seed=3").world is cam.world
    # seed alone keeps the current model
    assert cam.world.params["model"] == "pinhole"


def test_default_world_is_built_lazily():
    devices.set_world(None)
    try:
        w = devices.current_world()
        assert w is devices.current_world()
        assert w.cameras["cam0"][0].image_size == (1280, 800)
        assert w.params == {"model": "pinhole", "seed": 0, "image_size": (1280, 800)}
    finally:
        devices.set_world(None)


@pytest.mark.parametrize(
    "spec, message",
    [
        ("sim:stereo?colour=1", "unknown option 'colour'"),
        ("sim:stereo?seed=abc", "seed='abc' is not a valid int"),
        ("sim:stereo?seed", "must look like key=value"),
        ("sim:stereo?seed=1&seed=2", "given twice"),
        ("sim:quad", "use sim:stereo or sim:mono"),
        ("sim:stereo?camera=cam1", "unknown option 'camera'"),
    ],
)
def test_bad_camera_specs(small_world, spec, message):
    with pytest.raises(DeviceSpecError, match=message):
        open_camera(spec)


def test_linear_stage_spec(small_world):
    st = open_stage("sim:linear?time_scale=0&speed_mm_s=50")
    assert set(st.axes) == {"X", "Y", "Z"} and st.clock is small_world.clock
    st.open()
    t0 = small_world.clock.now()
    st.move_to(X=100)
    assert small_world.clock.now() - t0 == pytest.approx(100 / 50 + 50 / 100)
    with pytest.raises(DeviceSpecError, match="unknown option 'step_error_deg'"):
        open_stage("sim:linear?step_error_deg=1")


def test_bad_stage_specs(small_world):
    with pytest.raises(DeviceSpecError, match="use sim:turntable or sim:linear"):
        open_stage("sim:hexapod")
    with pytest.raises(DeviceSpecError, match="unknown option 'fail_after'"):
        open_stage("sim:turntable?fail_after=3")
    with pytest.raises(DeviceSpecError, match="time_scale must be >= 0"):
        open_stage("sim:turntable?time_scale=-2")
    with pytest.raises(DeviceSpecError, match="'tsai'"):
        open_stage("sim:turntable?model=tsai")


def test_a_power_cycled_turntable_renders_where_the_platter_stands(small_world):
    """After a power cycle the reported angle restarts at 0 but the board stays where it was: a
    resume without homing would pair new angles with old views."""
    cam, stage = open_camera("sim:stereo?noise=0"), open_stage("sim:turntable?time_scale=0")
    cam.open()
    stage.open()
    stage.home()
    stage.move_to(A=25)
    assert stage.reference().to_dict() == {"controller": "sim-turntable", "homed": True,
                                           "machine_position": {"A": 25.0}, "work_offset": {"A": 0.0}}
    stage.power_cycle()
    assert open_stage("sim:turntable").reference().homed is False  # the same stage, opened again
    assert stage.position() == {"A": 0.0} and cam.grab().meta["A_true_deg"] == 25
    stage.home()
    assert cam.grab().meta["A_true_deg"] == 0
