"""The public calibration data beside the repository (``../shared/data``; ``RIGCAL_SHARED_DATA``
points elsewhere), and what a data set's README gives that its files do not."""

from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("RIGCAL_SHARED_DATA", REPO / ".." / "shared" / "data")).resolve()

#: Willson's "Photometrics Star I" constants (tsai_willson_noncoplanar_synthetic's README), as a
#: sensor file for ``--sensor``: 23 µm elements, 576 × 384, nominal centre (258, 204)
WILLSON_SENSOR_YAML = "dx: 0.023\ndy: 0.023\nncx: 576\nnfx: 576\nimage_size: [576, 384]\ncx: 258\ncy: 204\n"
