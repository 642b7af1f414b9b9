"""The simulated rig of the desktop program (app/demos/sim_rig.py)."""

from __future__ import annotations

import pytest

from rigcal.app.demos.sim_rig import simulated_rig
from rigcal.drivers.sim.devices import set_world
from rigcal.drivers.specs import open_camera


@pytest.fixture
def rig():
    yield simulated_rig({"seed": 3, "image_size": (320, 200)})
    set_world(None)


def test_the_rig_is_the_world_its_parameters_build(rig):
    assert rig.params["seed"] == 3 and tuple(rig.params["image_size"]) == (320, 200)
    assert rig.target.to_dict() == rig.world.target.to_dict()
    plan = rig.plan(5)
    assert plan["camera"] == "sim:stereo" and len(plan["poses"]) == 5


def test_its_truth_follows_a_spec_that_asks_for_another_world(rig):
    before = rig.truth()
    open_camera("sim:stereo?seed=5")  # the devices panel may ask for another seed or model
    assert rig.params["seed"] == 5
    assert rig.truth() == rig.world.truth_dict() != before
