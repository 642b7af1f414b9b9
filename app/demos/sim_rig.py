"""The simulated rig the desktop program offers: a stereo head on a turntable (``sim:stereo``,
``sim:turntable``), its truth, its board and a plan that sweeps it.

The desktop program and its device host reach the simulator only through :func:`simulated_rig`
(the window passes the function to the host process, which calls it there), so that no module
outside ``app/demos`` imports ``rigcal.drivers.sim``.
"""

from __future__ import annotations

from typing import Any

from rigcal.drivers.sim.devices import current_world, set_world
from rigcal.drivers.sim.world import SimWorld, turntable_stereo_world


class SimulatedRig:
    """The simulated world that this process' ``sim:`` specs open, and what the desktop program
    asks of it. The world is looked up at each use: a spec with another ``model`` or ``seed``
    (``sim:stereo?model=fisheye``) makes a new one, and the truth must be that one's."""

    @property
    def world(self) -> SimWorld:
        return current_world()

    @property
    def params(self) -> dict[str, Any]:
        """The parameters that build this world again (``turntable_stereo_world(**params)``)."""
        return dict(self.world.params)

    @property
    def target(self) -> Any:
        """The board the simulated cameras see (a calib Target)."""
        return self.world.target

    def truth(self) -> dict[str, Any]:
        """The true rig and stage motions, in the ``calibration.yaml`` shape (``truth.yaml``)."""
        return self.world.truth_dict()

    def plan(self, poses: int | None = None) -> dict[str, Any]:
        """The rig's plan: a turntable sweep over the world's visible range (``poses`` evenly
        spaced if given), and on the two-axis rig its tilted poses (``rig_plan``)."""
        from rigcal.app.demos.turntable import rig_plan

        return rig_plan(self.world, poses)


def simulated_rig(params: dict[str, Any] | None = None) -> SimulatedRig:
    """The rig that this process' ``sim:`` device specs open: with ``params``, a new world built
    from them (``turntable_stereo_world``); without, the one they open now."""
    if params is not None:
        set_world(turntable_stereo_world(**params))
    return SimulatedRig()
