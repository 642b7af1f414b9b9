"""Every reader of the product, fed mutated versions of a valid file, refuses in one line or reads.

For each reader, hypothesis mutates a valid file (byte flips, truncation, inserted YAML nodes and
JSON values, deep nesting, huge numbers, anchors and aliases, NUL and non-UTF-8 bytes, values of
the wrong type) and the reader must either return or raise a subclass of ``RigcalError`` whose
message is one line, within a time budget per call (an alarm turns a hang into a failure). The
examples are derandomised (the same ones on every run) and counted; the counts are printed in
the terminal summary.
"""

from __future__ import annotations

import json
import signal
import struct
import time
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rigcal.calib.errors import RigcalError

FIXTURES = Path(__file__).resolve().parents[1] / "calib" / "io" / "fixtures"
#: wall-clock budget of one reader call (seconds); the slowest honest reader of a seed takes ~50 ms
CALL_BUDGET_S = 3.0
EXAMPLES = 150

COUNTS: dict[str, int] = {}
REFUSED: dict[str, int] = {}
FAILED: dict[str, int] = {}

#: text spliced into a file: YAML and JSON nodes a hostile or broken file may hold
SNIPPETS = [
    b"&a [1, 2]", b"*a", b"a: &x [1]\nb: [*x, *x]\n", b"[" * 3000, b"{" * 3000, b"- " * 500,
    b"9" * 5000, b"-" + b"7" * 400, b"1e999", b"-.inf", b".nan", b"NaN", b"\x00", b"\xff\xfe",
    b"\xe9", b"!!python/object/apply:os.system ['true']", b"!!binary aGVsbG8=", b"!!timestamp x",
    b"!foo 3", b"{[1]: 2}", b"? [1]\n: 2\n", b"? {a: 1}\n: 2\n", b": :", b"~", b"null", b"true", b"[]",
    b"{}", b"''", b'"\\x01"', b"2001-13-45", b"0x1F", b"0o17", b"1:30:00", b"<<: {a: 1}", b"<<: 3",
    b"\t", b"\r", b"\n  - x\n", b"---\n", b"...\n", b"%YAML 1.1\n", b"%TAG ! tag:x,2000:\n",
    b'"a": {"b": [1, 2', b"[1, [2, [3]]]", b"-1", b"0", b"1e308", b"\"" + b"x" * 3000 + b"\"",
]
#: replacement values for the value of a ``key: value`` or ``"key": value`` pair
VALUES = [
    b"[1, 2]", b"{a: 1}", b"'text'", b"null", b"true", b"-1", b"0", b"1e308", b"-1e308", b".inf",
    b"9" * 120, b"[[[[[]]]]]", b"[" * 200 + b"]" * 200, b"''", b"[null]", b"{1: 2}", b"1.5",
    b"100000", b"-100000", b"2e9", b"[0, 0, 0]", b'"x"', b"[1e999]", b"{}", b"[]",
]

_VALUE = __import__("re").compile(rb"(:\s*)([^\s{}\[\],#][^\n,}\]]*)")


@st.composite
def mutated(draw: st.DrawFn, seed: bytes) -> bytes:
    """``seed`` after 1-3 mutations."""
    data = bytearray(seed)
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["flip", "truncate", "insert", "value", "delete", "duplicate"]))
        n = len(data)
        at = draw(st.integers(0, max(n - 1, 0)))
        if op == "flip" and n:
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif op == "truncate":
            del data[at:]
        elif op == "insert":
            data[at:at] = draw(st.sampled_from(SNIPPETS))
        elif op == "delete" and n:
            del data[at : at + draw(st.integers(1, 40))]
        elif op == "duplicate" and n:
            data[at:at] = data[at : at + draw(st.integers(1, 200))]
        elif op == "value":
            spans = [m.span(2) for m in _VALUE.finditer(bytes(data))]
            if spans:
                a, b = draw(st.sampled_from(spans))
                data[a:b] = draw(st.sampled_from(VALUES))
    return bytes(data)


class Hang(Exception):
    """A reader ran past its budget."""


def _alarm(signum: int, frame: Any) -> None:
    raise Hang()


def _check(name: str, read: Callable[[], Any]) -> None:
    """Run ``read`` within the budget; anything but a return or a one-line RigcalError fails."""
    COUNTS[name] = COUNTS.get(name, 0) + 1
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, CALL_BUDGET_S)
    t0 = time.perf_counter()
    try:
        read()
    except Hang:
        FAILED[name] = FAILED.get(name, 0) + 1
        pytest.fail(f"{name}: the reader ran longer than {CALL_BUDGET_S} s")
    except RigcalError as e:
        REFUSED[name] = REFUSED.get(name, 0) + 1
        if "\n" in str(e) or not str(e).strip():
            FAILED[name] = FAILED.get(name, 0) + 1
            pytest.fail(f"{name}: a refusal that is not one line: {str(e)!r}")
    except BaseException:
        FAILED[name] = FAILED.get(name, 0) + 1
        raise
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    assert time.perf_counter() - t0 < CALL_BUDGET_S


FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                       HealthCheck.data_too_large])


# ---- seeds: one valid file per reader ---------------------------------------------------------------
def _calibration():
    from rigcal.calib.io.ros_camera_info import read_ros

    return read_ros(FIXTURES / "ros_prosilica.yaml")


def _written(tmp: Path, write: Callable[[Path], Any], name: str) -> bytes:
    p = tmp / name
    write(p)
    return p.read_bytes()


def _png() -> bytes:
    rng = np.random.default_rng(0)
    ok, buf = cv2.imencode(".png", rng.integers(0, 255, (24, 32), dtype=np.uint8))
    return buf.tobytes()


def _jpeg() -> bytes:
    rng = np.random.default_rng(0)
    ok, buf = cv2.imencode(".jpg", rng.integers(0, 255, (24, 32, 3), dtype=np.uint8))
    return buf.tobytes()


WILLSON = b"".join(b"%d %d %d %.3f %.3f\n" % (x, y, z, 300 + 10 * x + 0.5 * z, 200 + 10 * y)
                   for x in range(3) for y in range(3) for z in (0, 10))
CSV = b"".join(b"%g,%g,0,%g,%g,%d\n" % (0.03 * x, 0.03 * y, 100 + 20 * x, 80 + 20 * y, v)
               for v in range(2) for x in range(3) for y in range(3))
SENSOR = b"dx: 0.0088\ndy: 0.0066\nncx: 640\nnfx: 640\nimage_size: [640, 480]\ncx: 320\ncy: 240\n"
STORAGE = (b"<?xml version=\"1.0\"?>\n<opencv_storage>\n<image_1 type_id=\"opencv-matrix\">\n  <rows>2</rows>\n"
           b"  <cols>3</cols>\n  <dt>d</dt>\n  <data>\n    1. 2. 3. 4. 5. 6.</data></image_1>\n"
           b"<image_2>1 2 3</image_2>\n</opencv_storage>\n")
TRACKER = b"1 0 0 10\n0 1 0 20\n0 0 1 30\n0 0 0 1\n"
TARGET = b"type: charuco\nsquares: [11, 8]\nsquare: 0.03\nmarker: 0.022\ndictionary: DICT_5X5_100\n"
PLAN = b"""\
schema_version: 1
target: chessboard:9x6:0.03
camera: {device: sim:stereo, controls: {gain: 0}}
stage: {device: sim:turntable, axes: {A: {unit: deg, min: -90, max: 90, speed: 20},
                                      B: {unit: mm, min: -30, max: 30, speed: 10}}}
settle_s: 0.5
shots: 2
repeats: 2
retries: 1
exposures: [0.01, 0.02]
gates: {min_corners: 20}
poses:
  - sweep: {A: [0, 20, 10], B: [-10, 10, 20]}
  - {A: 45, shots: 1, exposures: [0.01, 0.02]}
  - {B: 3, settle_s: 1}
"""


def _seeds(tmp: Path) -> dict[str, bytes]:
    from rigcal.calib.io.calibration_yaml import write_calibration
    from rigcal.calib.io.colmap import write_colmap
    from rigcal.calib.io.json_format import write_json
    from rigcal.calib.io.opencv_omnidir import write_opencv_omnidir
    from rigcal.calib.io.opencv_yaml import write_opencv

    cal = _calibration()
    return {
        "calibration.yaml": _written(tmp, lambda p: write_calibration(cal, p), "c.yaml"),
        "calibration.json": _written(tmp, lambda p: write_json(cal, p), "c.json"),
        "opencv": _written(tmp, lambda p: write_opencv(cal, p), "o.yaml"),
        "ros": (FIXTURES / "ros_prosilica.yaml").read_bytes(),
        "kalibr": (FIXTURES / "kalibr_equidistant_stereo.yaml").read_bytes(),
        "opencv-xml": _written(tmp, lambda p: write_opencv(cal, p), "o.xml"),
        "colmap-txt": (FIXTURES / "colmap_doc_cameras.txt").read_bytes(),
        "colmap-bin": _written(tmp, lambda p: write_colmap(cal, p), "cameras.bin"),
        "mrcal": (FIXTURES / "mrcal_test_cam0.opencv8.cameramodel").read_bytes(),
        "orbslam3": (FIXTURES / "orbslam3_stereo_TUM-VI.yaml").read_bytes(),
        "vins": (FIXTURES / "vins_euroc_cam0_mei.yaml").read_bytes(),
        "opencv-omnidir": _written(tmp, lambda p: write_opencv_omnidir(_omnidir_calibration(), p), "omni.yml"),
        "basalt": (FIXTURES / "basalt_euroc_ds_calib.json").read_bytes(),
    }


def _omnidir_calibration():
    from rigcal.calib.calibration import Calibration, CameraResult, Residuals
    from rigcal.calib.models.omnidir import Omnidir

    return Calibration(method="import", cameras={"cam0": CameraResult(model=Omnidir.example())},
                       residuals=Residuals(rms_px=float("nan"), views=0, points=0))


@pytest.fixture(scope="module")
def seeds(tmp_path_factory) -> dict[str, bytes]:
    return _seeds(tmp_path_factory.mktemp("seeds"))


@pytest.fixture(scope="module", autouse=True)
def _report_counts(fuzz_stats):
    """The counts of this module go to the terminal summary (tests/fuzz/conftest.py)."""
    fuzz_stats["examples"], fuzz_stats["refused"], fuzz_stats["failed"] = COUNTS, REFUSED, FAILED
    yield


# ---- the readers ----------------------------------------------------------------------------------
def _calib_readers() -> dict[str, Callable[[Path], Any]]:
    from rigcal.calib.io.basalt import read_basalt
    from rigcal.calib.io.calibration_yaml import read_calibration
    from rigcal.calib.io.colmap import read_colmap
    from rigcal.calib.io.formats import detect_format, read_any
    from rigcal.calib.io.json_format import read_json
    from rigcal.calib.io.kalibr import read_kalibr
    from rigcal.calib.io.mrcal_model import read_mrcal
    from rigcal.calib.io.opencv_omnidir import read_opencv_omnidir
    from rigcal.calib.io.opencv_yaml import read_opencv
    from rigcal.calib.io.orbslam3 import read_orbslam3
    from rigcal.calib.io.ros_camera_info import read_ros
    from rigcal.calib.io.vins import read_vins

    return {
        "calibration.yaml": read_calibration,
        "calibration.json": read_json,
        "opencv": read_opencv,
        "opencv-xml": read_opencv,
        "ros": read_ros,
        "kalibr": read_kalibr,
        "colmap-txt": read_colmap,
        "colmap-bin": read_colmap,
        "mrcal": read_mrcal,
        "orbslam3": read_orbslam3,
        "vins": read_vins,
        "opencv-omnidir": read_opencv_omnidir,
        "basalt": read_basalt,
        "detect_format": lambda p: (detect_format(p), read_any(p)),
    }


#: the file name each reader is given (some formats are told apart by their suffix)
CALIB_FILE_NAMES = {"calibration.json": "in.json", "opencv-xml": "in.xml", "colmap-txt": "cameras.txt",
                    "colmap-bin": "cameras.bin", "mrcal": "in.cameramodel", "opencv-omnidir": "in.yml",
                    "basalt": "in.json"}


@pytest.mark.parametrize("name", ["calibration.yaml", "calibration.json", "opencv", "opencv-xml", "ros", "kalibr",
                                  "colmap-txt", "colmap-bin", "mrcal", "orbslam3", "vins", "opencv-omnidir",
                                  "basalt", "detect_format"])
def test_calibration_readers_survive_mutated_files(tmp_path, seeds, name):
    read = _calib_readers()[name]
    seed = seeds["calibration.yaml" if name == "detect_format" else name]
    path = tmp_path / CALIB_FILE_NAMES.get(name, "in.yaml")

    @FUZZ
    @given(mutated(seed))
    def run(data: bytes) -> None:
        path.write_bytes(data)
        _check(name, lambda: read(path))

    run()


POINT_SEEDS = {"willson": ("ncc.txt", WILLSON), "csv": ("p.csv", CSV), "sensor": ("SENSOR.yaml", SENSOR),
               "storage-xml": ("left.xml", STORAGE), "tracker": ("0.txt", TRACKER)}


@pytest.mark.parametrize("name", sorted(POINT_SEEDS))
def test_point_readers_survive_mutated_files(tmp_path, name):
    from rigcal.calib.io.points import read_points, read_sensor
    from rigcal.calib.io.stereo_points import read_storage_nodes, read_tracker_matrix

    file_name, seed = POINT_SEEDS[name]
    read = {"willson": lambda p: read_points(p, "willson"), "csv": lambda p: read_points(p, "csv"),
            "sensor": read_sensor, "storage-xml": read_storage_nodes, "tracker": read_tracker_matrix}[name]
    path = tmp_path / file_name

    @FUZZ
    @given(mutated(seed))
    def run(data: bytes) -> None:
        path.write_bytes(data)
        _check(name, lambda: read(path))

    run()


def test_calib1_and_zhang_point_readers_survive_mutated_files(tmp_path, shared_data):
    from rigcal.calib.io.points import read_points

    calib1 = (shared_data / "opencv_testdata_calib1_points" / "calib1.dat").read_bytes()
    zhang = shared_data / "zhang_1998_msr"
    model = (zhang / "Model.txt").read_bytes()[:2000] if (zhang / "Model.txt").is_file() else b"0 0\n1 0\n0 1\n1 1\n"
    (tmp_path / "z").mkdir()
    (tmp_path / "z" / "data1.txt").write_bytes(model)

    @FUZZ
    @given(mutated(calib1), mutated(model))
    def run(c1: bytes, m: bytes) -> None:
        (tmp_path / "calib1.dat").write_bytes(c1)
        _check("calib1", lambda: read_points(tmp_path / "calib1.dat", "calib1"))
        (tmp_path / "z" / "Model.txt").write_bytes(m)
        _check("zhang", lambda: read_points(tmp_path / "z", "zhang"))

    run()


def test_target_reader_survives_mutated_files(tmp_path):
    from rigcal.calib.targets import load_target

    path = tmp_path / "board.yaml"

    @FUZZ
    @given(mutated(TARGET))
    def run(data: bytes) -> None:
        path.write_bytes(data)
        _check("target", lambda: load_target(path))

    run()


def test_ray_table_reader_survives_mutated_headers(tmp_path):
    from rigcal.calib.io.ray_table import read_ray_table, write_ray_table

    path = tmp_path / "rays.yaml"
    write_ray_table(path, {"model": "x", "image_size": [4, 3]}, {"rays": np.zeros((3, 4, 3))})
    seed = path.read_bytes()

    @FUZZ
    @given(mutated(seed))
    def run(data: bytes) -> None:
        path.write_bytes(data)
        _check("ray-table", lambda: read_ray_table(path))

    run()


def test_image_reader_survives_mutated_images(tmp_path):
    from rigcal.calib.io.images import read_image

    seeds = {"png": _png(), "jpeg": _jpeg()}

    @FUZZ
    @given(st.sampled_from(sorted(seeds)).flatmap(lambda k: st.tuples(st.just(k), mutated(seeds[k]))))
    def run(case: tuple[str, bytes]) -> None:
        kind, data = case
        path = tmp_path / f"frame.{kind}"
        path.write_bytes(data)
        _check(f"image-{kind}", lambda: read_image(path))

    run()


# ---- the app's readers: plans, session.yaml, poses.jsonl --------------------------------------------
def test_plan_reader_survives_mutated_plans(tmp_path):
    from rigcal.app.capture.plan import load_plan

    path = tmp_path / "plan.yaml"

    @settings(FUZZ, max_examples=3 * EXAMPLES)
    @given(mutated(PLAN))
    def run(data: bytes) -> None:
        path.write_bytes(data)

        def read() -> None:
            plan = load_plan(path)
            plan.steps()  # a plan that loads must also expand, within the step cap
            plan.estimate_duration()

        _check("plan", read)

    run()


def _session(tmp: Path) -> Path:
    from rigcal.app.capture.session import PoseRecord, Session

    s = Session.create(tmp / "s", meta={"cameras": ["cam0", "cam1"], "target": "chessboard:9x6:0.03",
                                        "plan": json.loads(json.dumps({"schema_version": 1, "poses": [{"A": 1}]})),
                                        "devices": {"camera": "sim:stereo"}})
    rng = np.random.default_rng(1)
    for i in range(3):
        frames = {c: s.write_frame(c, i, rng.integers(0, 255, (12, 16), dtype=np.uint8)) for c in ("cam0", "cam1")}
        s.append_record(PoseRecord(i, {"A": 10.0 * i}, {"A": 10.0 * i + 0.01}, frames, 1e-4, {"ok": True}, 1e9 + i,
                                   extra={"pose": i, "shot": 0}))
    return s.path


def test_session_readers_survive_mutated_session_yaml_and_poses_jsonl(tmp_path):
    from rigcal.app.capture.session import Session

    root = _session(tmp_path)
    meta_seed = (root / "session.yaml").read_bytes()
    poses_seed = (root / "poses.jsonl").read_bytes()

    def read_session() -> None:
        s = Session.open(root)
        s.camera_names, s.target_spec  # noqa: B018 - the properties read the metadata

    def read_poses() -> None:
        s = Session(root, {})
        s.records()
        s.first_missing(5)

    @settings(FUZZ, max_examples=2 * EXAMPLES)
    @given(mutated(meta_seed), mutated(poses_seed))
    def run(meta: bytes, poses: bytes) -> None:
        (root / "session.yaml").write_bytes(meta)
        _check("session.yaml", read_session)
        (root / "poses.jsonl").write_bytes(poses)
        _check("poses.jsonl", read_poses)

    run()


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def test_the_fuzzer_finds_what_it_is_meant_to_find(tmp_path):
    # the harness itself: a reader that raises TypeError or hangs is caught as a failure
    with pytest.raises(pytest.fail.Exception, match="ran longer than"):
        _check("self-test", lambda: time.sleep(CALL_BUDGET_S + 1))
    with pytest.raises(TypeError):
        _check("self-test", lambda: {}[[1]])
    for d in (COUNTS, REFUSED, FAILED):
        d.pop("self-test", None)


def test_replay_camera_survives_mutated_frames_and_poses(tmp_path):
    from rigcal.drivers.replay import open_replay_camera

    root = _session(tmp_path)
    frame = root / "frames" / "cam1" / "000001.png"
    frame_seed = frame.read_bytes()
    poses_seed = (root / "poses.jsonl").read_bytes()

    def play() -> None:
        cam = open_replay_camera(str(root))
        cam.open()
        try:
            for _ in range(3):
                cam.grab()
        finally:
            cam.close()

    @FUZZ
    @given(mutated(frame_seed), mutated(poses_seed))
    def run(png: bytes, poses: bytes) -> None:
        frame.write_bytes(png)
        (root / "poses.jsonl").write_bytes(poses)
        _check("replay", play)

    run()


_LEAF = st.one_of(st.none(), st.booleans(), st.integers(-10**30, 10**30), st.floats(allow_nan=True),
                  st.text(max_size=6), st.sampled_from(["deg", "mm", "rad", "furlong", "A", "sweep", "sim:x"]))
_ANY = st.recursive(_LEAF, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                   st.dictionaries(st.one_of(st.text(max_size=3), st.integers()),
                                                                   inner, max_size=4)), max_leaves=12)


@st.composite
def plan_dicts(draw: st.DrawFn) -> dict[str, Any]:
    """A valid plan with 1-3 of its fields (at any depth) replaced by arbitrary plain data."""
    import yaml

    plan = yaml.safe_load(PLAN)
    for _ in range(draw(st.integers(1, 3))):
        node: Any = plan
        while isinstance(node, dict | list) and node and draw(st.booleans()):
            key = draw(st.sampled_from(sorted(node, key=str) if isinstance(node, dict) else range(len(node))))
            if not isinstance(node[key], dict | list) or not node[key]:
                break
            node = node[key]
        if isinstance(node, dict) and node:
            node[draw(st.sampled_from(sorted(node, key=str)))] = draw(_ANY)
        elif isinstance(node, list) and node:
            node[draw(st.integers(0, len(node) - 1))] = draw(_ANY)
    return plan


def test_plan_validation_survives_arbitrary_values_and_keeps_every_move_within_the_limits():
    from rigcal.app.capture.plan import MAX_STEPS, load_plan

    @settings(FUZZ, max_examples=2 * EXAMPLES)
    @given(plan_dicts())
    def run(data: dict[str, Any]) -> None:
        result: list[Any] = []
        _check("plan-dict", lambda: result.append(load_plan(data)))
        if result:
            plan = result[0]
            steps = plan.steps()
            assert len(steps) <= MAX_STEPS
            for step in steps:
                for axis, value in step.position.items():
                    ax = plan.axes.get(axis)
                    assert ax is None or ax.min <= value <= ax.max, (axis, value, ax)

    run()
