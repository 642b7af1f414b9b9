"""``rigcal devices``: the cameras (V4L2) and serial ports of this machine."""

from __future__ import annotations

import argparse

#: shown at the end of ``rigcal devices --help``
EXAMPLES = (
    "rigcal devices",
    "rigcal devices --no-controls --json",
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--no-controls", action="store_true", help="leave out the camera controls")
    parser.add_argument("--sysfs", default="/sys/class/video4linux", help=argparse.SUPPRESS)


def _camera_text(c) -> list[str]:
    ident = ", ".join(x for x in (c.bus_info, f"USB {c.usb_id}" if c.usb_id else "",
                                  f"serial {c.serial}" if c.serial else "") if x)
    lines = [f"  {c.path}  {c.card or c.name}" + (f"  ({ident})" if ident else "")]
    if c.error:
        lines.append(f"    {c.error}")
    elif not c.capture:
        lines.append("    not a capture device (metadata node)")
    for f in c.formats:
        sizes = ", ".join(f"{s.width}x{s.height}@{'/'.join(f'{r:g}' for r in s.fps) or '?'}" for s in f.sizes)
        lines.append(f"    {f.fourcc:<5} {f.description}: {sizes}")
    for k in c.controls:
        menu = f" {{{', '.join(f'{i}: {n}' for i, n in k.menu.items())}}}" if k.menu else ""
        lines.append(f"    control {k.name}: {k.value} [{k.minimum}..{k.maximum} step {k.step}, "
                     f"default {k.default}]{menu}")
    return lines


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rigcal.app.cli import emit
    from rigcal.drivers.ports import list_ports
    from rigcal.drivers.v4l2.enumerate import list_cameras

    cameras = list_cameras(Path(args.sysfs))
    if args.no_controls:
        for c in cameras:
            c.controls = []
    ports = list_ports()
    lines = ["Cameras (V4L2):"]
    if cameras:
        for c in cameras:
            lines += _camera_text(c)
    else:
        lines.append("  none found (no /dev/video* device on this machine)")
    lines.append("Serial ports:")
    if ports:
        for p in ports:
            extra = ", ".join(x for x in (f"USB {p.usb_id}" if p.usb_id else "",
                                          f"serial {p.serial_number}" if p.serial_number else "") if x)
            lines.append(f"  {p.device}  {p.description}" + (f"  ({extra})" if extra else ""))
    else:
        lines.append("  none found")
    summary = {"ok": True, "cameras": [c.as_dict() for c in cameras], "serial_ports": [p.as_dict() for p in ports]}
    emit(args, summary, "\n".join(lines))
    return 0
