"""The published figures of seed 001 (Horaud, Csurka & Demirdjian 2000), Tables I and II.

Each table calibrates a real stereo rig from natural features and compares it with an off-line
calibration taken as the truth; the "reconstruction error" row gives |dα|/α, |dkα|/α, |du0|/α,
|dv0|/α (eq. 27) in %, left camera then right camera. Table I: 5 general motions; Table II: 6
planar motions in 6 distinct planes (Corollary 1.2).
"""

from __future__ import annotations

#: The parameters of each camera, in the order of the tables' columns.
PARAMS = ("alpha", "k_alpha", "u0", "v0")

#: {case: {"table", "motions", "left", "right"}}: errors in % of α per camera, in PARAMS order.
PAPER_TABLES: dict[str, dict] = {
    "general": {"table": "Table I", "motions": "5 general motions",
                "left": (0.65, 0.52, 0.52, 1.9), "right": (1.25, 1.4, 0.59, 1.4)},
    "planar": {"table": "Table II", "motions": "6 planar motions in 6 distinct planes",
               "left": (1.37, 2.08, 0.32, 0.84), "right": (1.25, 1.25, 0.06, 0.46)},
}
