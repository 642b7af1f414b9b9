"""Device listing from a sysfs tree and the fake kernel; the ``rigcal devices`` command."""

from __future__ import annotations

import argparse
import json

from rigcal.app.cli import devices
from rigcal.drivers.v4l2 import abi
from rigcal.drivers.v4l2.enumerate import list_cameras
from rigcal.drivers.v4l2.fake_kernel import FakeKernel


def fake_sysfs(root):
    """Two UVC nodes of one USB camera (capture + metadata) and one unreadable node."""
    usb = root / "devices" / "pci0000:00" / "usb1" / "1-2"
    iface = usb / "1-2:1.0"
    iface.mkdir(parents=True)
    (usb / "idVendor").write_text("046d\n")
    (usb / "idProduct").write_text("0825\n")
    (usb / "serial").write_text("A1B2C3D4\n")
    cls = root / "class" / "video4linux"
    for n, name in ((0, "UVC Camera (046d:0825)"), (1, "UVC Camera (046d:0825)"), (10, "vivid")):
        node = cls / f"video{n}"
        node.mkdir(parents=True)
        (node / "name").write_text(name + "\n")
        if n < 2:
            (node / "device").symlink_to(iface)
    return cls


def opener(path):
    if path.endswith("video0"):
        return FakeKernel(card="UVC Camera (046d:0825)", formats={"MJPG": [(640, 480)], "YUYV": [(320, 240)]},
                          fps=(30.0,))
    if path.endswith("video1"):
        return FakeKernel(caps=abi.CAP_META_CAPTURE | abi.CAP_STREAMING)
    raise PermissionError(13, "Permission denied")


def test_listing_names_usb_identity_formats_and_controls(tmp_path):
    cams = list_cameras(fake_sysfs(tmp_path), tmp_path / "dev", opener=opener)
    assert [c.path.rsplit("/", 1)[1] for c in cams] == ["video0", "video1", "video10"]
    c0, c1, c10 = cams
    assert (c0.serial, c0.usb_id, c0.capture, c0.driver) == ("A1B2C3D4", "046d:0825", True, "uvcvideo")
    assert [(f.fourcc, [(s.width, s.height, s.fps) for s in f.sizes]) for f in c0.formats] == [
        ("MJPG", [(640, 480, (30.0,))]), ("YUYV", [(320, 240, (30.0,))])]
    assert {k.name for k in c0.controls} >= {"Exposure (Absolute)", "Gain", "Focus, Auto"}
    assert c1.capture is False and c1.formats == [] and c1.serial == "A1B2C3D4"
    assert c10.error.startswith("cannot open") and c10.usb_id == ""
    text = "\n".join(devices._camera_text(c0) + devices._camera_text(c1))
    assert "video0  UVC Camera (046d:0825)  (usb-0000:00:14.0-1, USB 046d:0825, serial A1B2C3D4)" in text
    assert "MJPG  Motion-JPEG: 640x480@30" in text and "control Exposure, Auto: 3 [0..3 step 1" in text
    assert "not a capture device (metadata node)" in text


def test_no_cameras_is_an_empty_list(tmp_path):
    assert list_cameras(tmp_path / "nothing") == []


class _Port:
    device, description, vid, pid = "/dev/ttyUSB0", "USB2.0-Serial", 0x1A86, 0x7523
    serial_number, manufacturer, product, location = "5678", "QinHeng", "CH340", "1-3"


def _args(*argv):
    p = argparse.ArgumentParser()
    p.add_argument("--json", action="store_true")
    devices.add_arguments(p)
    return p.parse_args(list(argv))


def test_devices_command_says_plainly_when_there_are_none(tmp_path, capsys, monkeypatch):
    from serial.tools import list_ports

    monkeypatch.setattr(list_ports, "comports", lambda: [])
    assert devices.run(_args("--sysfs", str(tmp_path))) == 0
    out = capsys.readouterr().out
    assert "Cameras (V4L2):\n  none found" in out and "Serial ports:\n  none found" in out


def test_devices_command_json_lists_cameras_and_ports(tmp_path, capsys, monkeypatch):
    from serial.tools import list_ports

    monkeypatch.setattr(list_ports, "comports", lambda: [_Port()])
    assert devices.run(_args("--json", "--sysfs", str(fake_sysfs(tmp_path)))) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["ok"] is True
    assert d["serial_ports"] == [{"device": "/dev/ttyUSB0", "description": "USB2.0-Serial", "usb_id": "1a86:7523",
                                  "serial_number": "5678", "manufacturer": "QinHeng", "product": "CH340",
                                  "location": "1-3"}]
    assert [c["usb_id"] for c in d["cameras"]] == ["046d:0825", "046d:0825", ""]
    assert all(c["error"].startswith("cannot open") for c in d["cameras"])  # no such /dev nodes here
