"""The simulated scenarios of ``rigcal demo`` (the only importers of ``rigcal.drivers.sim`` outside
``drivers`` and the tests)."""
