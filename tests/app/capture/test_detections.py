"""The detection store: one npz per pose, read back only by a detector that would find the same."""

from __future__ import annotations

import numpy as np

from rigcal.app.capture.detections import (
    DetectorInfo,
    detections_path,
    load_detections,
    store_detections,
)
from rigcal.app.capture.session import Session
from rigcal.calib.detect import Detection

BOARD = {"type": "chessboard", "cols": 10, "rows": 7, "square_m": 0.03}


def _detection(n: int, seed: int) -> Detection:
    rng = np.random.default_rng(seed)
    return Detection(np.arange(n, dtype=np.int64) * 2, rng.uniform(0, 640, (n, 2)), rng.uniform(0, 0.3, (n, 3)))


def test_stored_corners_read_back_bit_for_bit_and_only_when_they_fit(tmp_path):
    s = Session.create(tmp_path / "s", meta={"target": "chessboard:10x7:0.03"})
    info = DetectorInfo(BOARD, "classic", "0.1.0")
    dets = {"cam0": _detection(54, 0), "cam1": Detection.empty()}
    store_detections(s, 12, dets, info)
    assert detections_path(s, 12).name == "000012.npz"
    back = load_detections(s, 12, DetectorInfo(dict(reversed(BOARD.items())), "classic", "0.2.0"))
    assert set(back) == {"cam0", "cam1"} and len(back["cam1"]) == 0
    for key in ("ids", "q", "p_board"):
        assert getattr(back["cam0"], key).tobytes() == getattr(dets["cam0"], key).tobytes()
    assert load_detections(s, 12, DetectorInfo(BOARD, "sb", "0.1.0")) is None  # another method
    assert load_detections(s, 12, DetectorInfo({**BOARD, "cols": 9}, "classic", "0.1.0")) is None  # another board
    assert load_detections(s, 13, info) is None  # none stored
    detections_path(s, 12).write_bytes(detections_path(s, 12).read_bytes()[:100])  # torn
    assert load_detections(s, 12, info) is None
    assert not [p for p in (s.path / "detections").iterdir() if p.name.startswith(".tmp-")]


def test_the_chessboard_finder_is_stored_and_an_older_store_reads_without_it(tmp_path):
    import dataclasses
    import io
    import json

    s = Session.create(tmp_path / "s", meta={"target": "chessboard:10x7:0.03"})
    info = DetectorInfo(BOARD, "auto", "0.1.0")
    found = dataclasses.replace(_detection(54, 1), finder="sb")
    store_detections(s, 3, {"cam0": found, "cam1": Detection.empty()}, info)
    back = load_detections(s, 3, info)
    assert back["cam0"].finder == "sb" and back["cam1"].finder == ""
    # a store written before the finder was kept: the same corners, no finder
    with np.load(detections_path(s, 3)) as z:
        older = {k: z[k] for k in z.files if not k.endswith("/finder")}
    buf = io.BytesIO()
    np.savez(buf, **older)
    detections_path(s, 3).write_bytes(buf.getvalue())
    back = load_detections(s, 3, info)
    assert back["cam0"].finder == "" and back["cam0"].q.tobytes() == found.q.tobytes()
    assert json.loads(str(older["detector_info"]))["method"] == "auto"
