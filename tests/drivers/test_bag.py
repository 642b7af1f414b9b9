"""Bags as camera input: every bag kind, every image encoding, stamp matching, the replay:BAG camera."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.typesys import Stores, get_typestore

from rigcal.drivers.bag import (
    BagError,
    BagReader,
    decode_compressed_image,
    decode_raw_image,
    is_bag,
    match_stamps,
)
from rigcal.drivers.errors import CameraError, DeviceSpecError
from rigcal.drivers.replay import ReplayCamera
from rigcal.drivers.specs import open_camera
from rigcal.testing.bags import COMPRESSED, IMAGE, T0, compressed, raw, write_messages


@pytest.fixture
def pattern() -> np.ndarray:
    """A 12×16 BGR test image whose three channels differ everywhere."""
    y, x = np.mgrid[0:12, 0:16]
    return np.stack([x * 15, y * 20, 255 - x * 10 - y * 5], axis=2).astype(np.uint8)


@pytest.mark.parametrize("kind", ["ros1", "db3", "mcap"])
def test_every_bag_kind_reads_back_every_encoding(tmp_path, pattern, kind):
    """One topic per encoding, written as a recorder would; each frame decodes to the product's
    convention: BGR colour, mono as (H, W), 16 bits kept, padding rows skipped."""
    gray = cv2.cvtColor(pattern, cv2.COLOR_BGR2GRAY)
    deep = (gray.astype(np.uint16) * 257 + 3).astype(np.uint16)
    rggb = np.zeros((12, 16), np.uint8)  # the pattern's Bayer mosaic, R at (0, 0)
    rggb[0::2, 0::2] = pattern[0::2, 0::2, 2]
    rggb[0::2, 1::2] = pattern[0::2, 1::2, 1]
    rggb[1::2, 0::2] = pattern[1::2, 0::2, 1]
    rggb[1::2, 1::2] = pattern[1::2, 1::2, 0]
    msgs = [
        ("/mono8", IMAGE, T0, raw(gray, "mono8", pad=4)),
        ("/mono16", IMAGE, T0, raw(deep, "mono16")),
        ("/mono16be", IMAGE, T0, raw(deep, "16UC1", bigendian=True)),
        ("/bgr8", IMAGE, T0, raw(pattern, "bgr8", pad=2)),
        ("/rgb8", IMAGE, T0, raw(pattern[:, :, ::-1].copy(), "rgb8")),
        ("/bayer", IMAGE, T0, raw(rggb, "bayer_rggb8")),
        ("/png", COMPRESSED, T0, compressed(pattern, ".png", "bgr8; png compressed bgr8")),
        ("/jpeg", COMPRESSED, T0, compressed(gray, ".jpg", "mono8; jpeg compressed mono8")),
    ]
    path = write_messages(tmp_path / ("rec.bag" if kind == "ros1" else "rec"), kind, msgs)
    got = {}
    for topic in [m[0] for m in msgs]:
        reader = BagReader(path, [topic])
        index = reader.open()
        assert index.counts == {topic: 1} and index.sets == [(0,)] and index.stamps_ns == [T0]
        got[topic] = next(reader.frame_sets())[1][0]
        reader.close()
    assert np.array_equal(got["/mono8"], gray)
    assert got["/mono16"].dtype == np.uint16 and np.array_equal(got["/mono16"], deep)
    assert np.array_equal(got["/mono16be"], deep)
    assert np.array_equal(got["/bgr8"], pattern) and np.array_equal(got["/rgb8"], pattern)
    assert np.array_equal(got["/png"], pattern)
    assert got["/bayer"].shape == (12, 16, 3)
    # demosaicing is exact where the colours are flat: compare the interior to the pattern loosely
    assert np.abs(got["/bayer"][2:-2, 2:-2].astype(int) - pattern[2:-2, 2:-2]).mean() < 12
    assert got["/jpeg"].shape == (12, 16) and np.abs(got["/jpeg"].astype(int) - gray).max() <= 12


def test_a_db3_folder_and_its_file_read_the_same(tmp_path, pattern):
    folder = tmp_path / "rec"
    db3 = write_messages(folder, "db3", [("/cam", IMAGE, T0 + k, raw(pattern, "bgr8")) for k in range(3)])
    assert is_bag(folder) and is_bag(db3) and not is_bag(tmp_path) and not is_bag(tmp_path / "none.bag")
    for p in (folder, db3):
        reader = BagReader(p)  # the bag's one image topic
        assert reader.open().topics == ["/cam"] and len(reader.index.sets) == 3
        reader.close()


def test_stamps_match_by_mutual_nearest_within_the_skew():
    """Left at 0, 33, 66, 100 ms; right at 1, 40 (7 ms off), 67 ms and one extra at 70 ms.
    With 5 ms: 0↔1 and 66↔67 (67 is nearer 66 than 70 is); 33↔40 is too far; 100 has no partner."""
    ms = 1_000_000
    left = [0, 33 * ms, 66 * ms, 100 * ms]
    right = [1 * ms, 40 * ms, 70 * ms, 67 * ms]
    assert match_stamps([left, right], 5 * ms) == [(0, 0), (2, 3)]
    assert match_stamps([left, right], 8 * ms) == [(0, 0), (1, 1), (2, 3)]
    # a third topic must match too; a single topic keeps every frame in stamp order
    assert match_stamps([left, right, [0, 66 * ms]], 5 * ms) == [(0, 0, 0), (2, 3, 1)]
    assert match_stamps([[30, 10, 20]], 0) == [(1,), (2,), (0,)]


def test_unmatched_frames_are_counted_per_topic(tmp_path, pattern):
    ms = 1_000_000
    msgs = [("/l", IMAGE, T0 + k * 33 * ms, raw(pattern, "bgr8")) for k in range(5)]
    msgs += [("/r", IMAGE, T0 + k * 33 * ms + 2 * ms, raw(pattern, "bgr8")) for k in (0, 1, 3)]
    msgs += [("/r", IMAGE, T0 + 4 * 33 * ms + 20 * ms, raw(pattern, "bgr8"))]  # 20 ms late
    reader = BagReader(write_messages(tmp_path / "r.bag", "ros1", msgs), ["/l", "/r"], max_skew_s=0.005)
    index = reader.open()
    assert index.sets == [(0, 0), (1, 1), (3, 2)]
    assert index.unmatched == {"/l": 2, "/r": 1} and index.counts == {"/l": 5, "/r": 4}
    assert index.skews_ns == [2 * ms] * 3 and index.to_dict()["largest_skew_s"] == pytest.approx(0.002)
    assert [pos for pos, _ in reader.frame_sets()] == [0, 1, 2]
    reader.close()


def test_zero_header_stamps_fall_back_to_the_log_time(tmp_path, pattern):
    msgs = [(t, IMAGE, 0, raw(pattern, "bgr8")) for _ in range(3) for t in ("/l", "/r")]
    reader = BagReader(write_messages(tmp_path / "z.bag", "ros1", msgs), ["/l", "/r"])
    index = reader.open()
    reader.close()
    # every message was logged at 1 ms: log time matches them all, one by one
    assert index.stamp_source == "log" and len(index.sets) == 1 and index.unmatched == {"/l": 2, "/r": 2}


def test_missing_topics_are_refused_with_the_image_topics_the_bag_has(tmp_path, pattern):
    ts = get_typestore(Stores.ROS1_NOETIC)
    path = write_messages(tmp_path / "t.bag", "ros1", [("/left/image_raw", IMAGE, T0, raw(pattern, "bgr8")),
                                                        ("/left/compressed", COMPRESSED, T0,
                                                         compressed(pattern, ".png", "png"))])
    with Writer1(tmp_path / "n.bag") as w:  # a bag with no image topic at all
        c = w.add_connection("/imu", "std_msgs/msg/String", typestore=ts)
        w.write(c, 1, ts.serialize_ros1(ts.types["std_msgs/msg/String"](data="x"), "std_msgs/msg/String"))
    with pytest.raises(BagError, match=r"'/right/image_raw' is not in the bag; its image topics: "
                                       r"/left/compressed \(1 CompressedImage\), /left/image_raw \(1 Image\)"):
        BagReader(path, ["/left/image_raw", "/right/image_raw"]).open()
    with pytest.raises(BagError, match="several image topics; choose them"):
        BagReader(path).open()
    with pytest.raises(BagError, match=r"no Image or CompressedImage topic \(topics: /imu\)"):
        BagReader(tmp_path / "n.bag").open()
    with pytest.raises(BagError, match="does not exist"):
        BagReader(tmp_path / "gone.mcap").open()


def _msg(**fields):
    return SimpleNamespace(**fields)


def test_raw_images_are_checked_against_their_header():
    ok = {"height": 4, "width": 5, "encoding": "mono8", "is_bigendian": 0, "step": 5, "data": np.zeros(20, np.uint8)}
    assert decode_raw_image(_msg(**ok), "m").shape == (4, 5)
    with pytest.raises(BagError, match="needs 20 bytes, the message holds 19"):
        decode_raw_image(_msg(**(ok | {"data": np.zeros(19, np.uint8)})), "m")
    with pytest.raises(BagError, match="with step 4 needs"):
        decode_raw_image(_msg(**(ok | {"step": 4})), "m")
    with pytest.raises(BagError, match="'yuv422' is not read"):
        decode_raw_image(_msg(**(ok | {"encoding": "yuv422"})), "m")
    with pytest.raises(BagError, match="more than the 19 allowed"):
        decode_raw_image(_msg(**ok), "m", max_pixels=19)
    with pytest.raises(BagError, match="0×4 pixels"):
        decode_raw_image(_msg(**(ok | {"width": 0})), "m")


def test_compressed_images_pass_the_product_image_budget():
    """A PNG whose header claims 100000×100000 pixels is refused before any decode; a PNG cut
    short and bytes that are no image are refused by name."""
    png = cv2.imencode(".png", np.zeros((8, 8), np.uint8))[1].tobytes()
    huge = bytearray(png)
    huge[16:24] = (100_000).to_bytes(4, "big") * 2
    with pytest.raises(BagError, match=r"100000×100000 = 10000000000 pixels, more than the 100000000 allowed"):
        decode_compressed_image(_msg(format="png", data=np.frombuffer(bytes(huge), np.uint8)), "m")
    with pytest.raises(BagError, match="truncated PNG"):
        decode_compressed_image(_msg(format="png", data=np.frombuffer(png[:-20], np.uint8)), "m")
    with pytest.raises(BagError, match="is not a PNG, JPEG"):
        decode_compressed_image(_msg(format="jpeg", data=np.frombuffer(b"hello world", np.uint8)), "m")
    with pytest.raises(BagError, match="compressedDepth"):
        decode_compressed_image(_msg(format="16UC1; compressedDepth", data=np.frombuffer(png, np.uint8)), "m")


def test_replay_bag_camera_plays_matched_pairs_with_their_stamps(tmp_path, pattern):
    ms = 1_000_000
    msgs = []
    for k in range(3):
        msgs.append(("/left", IMAGE, T0 + k * 100 * ms, raw(np.full((6, 8), k, np.uint8), "mono8")))
        msgs.append(("/right", IMAGE, T0 + k * 100 * ms + 3 * ms, raw(np.full((6, 8), 10 + k, np.uint8), "mono8")))
    path = write_messages(tmp_path / "rec", "mcap", msgs)
    cam = open_camera(f"replay:{path}?topics=/left,/right&loop=1")
    cam.open()
    info = cam.info()
    assert [(s.name, s.width, s.height, s.pixel_format) for s in info.streams] == [("cam0", 8, 6, "GRAY8"),
                                                                                    ("cam1", 8, 6, "GRAY8")]
    sets = [cam.grab() for _ in range(4)]
    cam.close()
    assert [int(s.frames["cam0"].image[0, 0]) for s in sets] == [0, 1, 2, 0]
    assert [int(s.frames["cam1"].image[0, 0]) for s in sets] == [10, 11, 12, 10]
    assert sets[1].frames["cam0"].timestamp_s == pytest.approx(T0 / 1e9 + 0.1)
    assert sets[3].frames["cam0"].timestamp_s == pytest.approx(T0 / 1e9 + 0.3)  # the loop goes on in time
    assert sets[0].skew_s == pytest.approx(0.003) and sets[2].meta["messages"] == {"/left": 2, "/right": 2}
    # without loop the replay ends; a tight skew matches nothing and says so
    cam = open_camera(f"replay:{path}", topics=["/left", "/right"])
    cam.open()
    for _ in range(3):
        cam.grab()
    with pytest.raises(CameraError, match="end of replay after 3 frame sets"):
        cam.grab()
    cam.close()
    with pytest.raises(CameraError, match="raise max_skew"):
        open_camera(f"replay:{path}?topics=/left,/right&max_skew=0.001").open()
    with pytest.raises(CameraError, match="image topics"):
        open_camera(f"replay:{path}?topics=/front").open()


def test_replay_spec_options_and_folders(tmp_path, pattern):
    path = write_messages(tmp_path / "r.bag", "ros1", [("/cam", IMAGE, T0, raw(pattern, "bgr8"))])
    with pytest.raises(DeviceSpecError, match="unknown option 'fps=3'"):
        open_camera(f"replay:{path}?fps=3")
    with pytest.raises(DeviceSpecError, match="max_skew"):
        open_camera(f"replay:{path}?max_skew=-1")
    assert isinstance(open_camera(f"replay:{tmp_path}"), ReplayCamera)  # a folder is still the folder replay
    cam = open_camera(f"replay:{path}")
    cam.open()
    assert np.array_equal(cam.grab().frames["cam0"].image, pattern)
    with pytest.raises(CameraError, match="no controls"):
        cam.set_controls(exposure=0.01)
    cam.close()


def test_a_damaged_bag_is_one_bag_error(tmp_path):
    for name, data in (("x.bag", b"#ROSBAG V2.0\n" + b"\x00" * 64), ("x.mcap", b"\x89MCAP0\r\n" + b"\x01" * 40),
                       ("x.db3", b"SQLite format 3\x00" + b"\x00" * 100)):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(BagError, match=f"bag {tmp_path / name} "):
            BagReader(tmp_path / name).open()
