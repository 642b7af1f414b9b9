"""The two-axis simulated rig: the turntable on a tilt cradle (axis B), against transforms
computed by hand, its truth, and the one-axis rig unchanged beside it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from rigcal.drivers.errors import DeviceSpecError
from rigcal.drivers.sim.turntable import SimTurntable
from rigcal.drivers.sim.world import T_stage_tool, TiltCradle, turntable_stereo_world


@pytest.fixture(scope="module")
def world():
    return turntable_stereo_world("pinhole", seed=0, tilt=True)


def Rx(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def test_the_cradle_turns_about_its_hinge_line() -> None:
    cradle = TiltCradle((1.0, 0.0, 0.0), (0.0, -0.40, 0.0))
    T = cradle.T_stage_tilt(30.0)
    assert np.allclose(T[:3, :3], Rx(30.0), atol=1e-15)
    # a point 0.25 m behind the hinge and 0.22 m above it, turned by hand: (y, z) -> Rx (y, z)
    p = np.array([0.015, -0.15, 0.22])
    rel = p - np.array([0.0, -0.40, 0.0])
    expect = np.array([0.015, -0.40 + rel[1] * math.cos(math.pi / 6) - rel[2] * 0.5,
                       rel[1] * 0.5 + rel[2] * math.cos(math.pi / 6)])
    assert np.allclose(T[:3, :3] @ p + T[:3, 3], expect, atol=1e-15)
    assert np.allclose(cradle.T_stage_tilt(0.0), np.eye(4))
    with pytest.raises(DeviceSpecError, match="horizontal"):
        TiltCradle((0.0, 0.0, 1.0))


def test_T_rig_board_is_the_two_axis_chain(world) -> None:
    for A, B in ((-20.0, 0.0), (0.0, 30.0), (20.0, -45.0)):
        expect = world.T_rig_stage @ world.tilt.T_stage_tilt(B) @ T_stage_tool(A) @ world.T_tool_board
        assert np.allclose(world.T_rig_board(A, B), expect, atol=1e-15)
    # at B = 0 the board moves as on a turntable alone
    assert np.allclose(world.T_rig_board(15.0, 0.0), world.T_rig_stage @ T_stage_tool(15.0) @ world.T_tool_board)
    # a tilt moves every point of the hinge nowhere, and turns the turntable axis by B about it
    t = world.truth_dict()["stage"]["tilt"]
    hinge, u = np.array(t["point_on_axis_rig"]), np.array(t["axis_rig"])
    dT = world.T_rig_board(0.0, 30.0) @ np.linalg.inv(world.T_rig_board(0.0, 0.0))
    for s in (0.0, 0.3):
        x = hinge + s * u
        assert np.allclose(dT[:3, :3] @ x + dT[:3, 3], x, atol=1e-12)
    a0 = world.T_rig_stage[:3, 2]
    assert math.degrees(math.acos(np.clip(a0 @ (dT[:3, :3] @ a0), -1, 1))) == pytest.approx(30.0, abs=1e-9)


def test_the_stage_has_both_axes_and_the_board_follows_its_true_position(world) -> None:
    assert sorted(world.stage.axes) == ["A", "B"] and world.stage.axes["B"].unit == "deg"
    world.stage.open()
    try:
        world.stage.move_to(A=20.0, B=0.0)
        world.stage.move_to(B=-30.0)  # B alone: A stays
        assert world.stage.position() == {"A": 20.0, "B": -30.0}
        assert np.allclose(world.T_rig_board(), world.T_rig_board(20.0, -30.0))
        d = yaml.safe_load(yaml.safe_dump(world.truth_dict()))
        tilt = d["stage"]["tilt"]
        assert tilt["axis"] == "B" and tilt["pivot_stage"] == [0.0, -0.4, 0.0]
        assert tilt["commanded_positions"] == [0.0, -30.0] and tilt["current_true_deg"] == -30.0
        assert d["stage"]["commanded_positions"] == [20.0]  # the B-only move is no move of A
    finally:
        world.stage.home()


def test_the_turntable_alone_is_unchanged_and_has_no_B() -> None:
    w = turntable_stereo_world("pinhole", seed=0)
    assert w.tilt is None and sorted(w.stage.axes) == ["A"] and "tilt" not in w.truth_dict()["stage"]
    assert w.params == {"model": "pinhole", "seed": 0, "image_size": (1280, 800)}
    assert np.allclose(w.T_rig_board(10.0, 0.0), w.T_rig_board(10.0))
    with pytest.raises(DeviceSpecError, match="no tilt cradle"):
        w.T_rig_board(10.0, 5.0)
    with pytest.raises(DeviceSpecError, match="pinhole"):
        turntable_stereo_world("fisheye", tilt=True)
    stage = SimTurntable(tilt_limits_deg=(-50.0, 50.0), time_scale=0.0)
    assert stage.axes["B"].min == -50.0 and stage.axes["B"].max == 50.0


def test_a_spec_opens_the_two_axis_rig() -> None:
    from rigcal.drivers.sim.devices import open_sim_stage, set_world

    try:
        set_world(turntable_stereo_world("pinhole", seed=0))
        assert sorted(open_sim_stage("turntable?tilt=1").axes) == ["A", "B"]
        assert sorted(open_sim_stage("turntable?tilt=0").axes) == ["A"]
        with pytest.raises(DeviceSpecError, match="tilt"):
            open_sim_stage("turntable?tilt=maybe")
    finally:
        set_world(None)
