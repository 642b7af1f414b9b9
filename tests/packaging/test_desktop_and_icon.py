"""The desktop entry and the icon: the keys a launcher reads, and an icon drawn by its own script."""

from __future__ import annotations

import argparse
import configparser
import importlib.util
import shlex
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[2]
DESKTOP = REPO / "packaging" / "rigcal.desktop"
ICONS = REPO / "packaging" / "icons"

#: Desktop Entry Specification 1.5: keys of an Application entry, and the registered main categories
KEYS = {"Type", "Version", "Name", "GenericName", "NoDisplay", "Comment", "Icon", "Hidden", "OnlyShowIn",
        "NotShowIn", "DBusActivatable", "TryExec", "Exec", "Path", "Terminal", "Actions", "MimeType",
        "Categories", "Implements", "Keywords", "StartupNotify", "StartupWMClass", "PrefersNonDefaultGPU",
        "SingleMainWindow"}
MAIN_CATEGORIES = {"AudioVideo", "Audio", "Video", "Development", "Education", "Game", "Graphics", "Network",
                   "Office", "Science", "Settings", "System", "Utility"}


def entry() -> configparser.SectionProxy:
    cp = configparser.ConfigParser(interpolation=None, strict=True)
    cp.optionxform = str  # keys are case-sensitive
    cp.read_string(DESKTOP.read_text(encoding="utf-8"))
    assert cp.sections() == ["Desktop Entry"]
    return cp["Desktop Entry"]


def make_icon_module():
    spec = importlib.util.spec_from_file_location("make_icon", REPO / "packaging" / "make_icon.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_desktop_entry_starts_the_gui_of_the_rigcal_command():
    e = entry()
    assert set(e) <= KEYS, f"keys outside the specification: {set(e) - KEYS}"
    assert (e["Type"], e["Name"], e["Icon"], e["Terminal"], e["TryExec"]) == (
        "Application", "rigcal", "rigcal", "false", "rigcal")
    argv = shlex.split(e["Exec"])
    assert argv[:2] == ["rigcal", "gui"]
    # the arguments after "gui" parse with the gui subcommand's own parser
    from rigcal.app.cli import gui

    p = argparse.ArgumentParser(prog="rigcal gui")
    gui.add_arguments(p)
    args = p.parse_args(argv[2:])
    assert args.session is None and args.no_reopen is False
    assert callable(gui.run)


def test_desktop_entry_lists_are_terminated_and_categories_registered():
    e = entry()
    for key in ("Categories", "Keywords"):
        assert e[key].endswith(";"), f"{key} must end with ';'"
    categories = e["Categories"].rstrip(";").split(";")
    assert MAIN_CATEGORIES & set(categories) == {"Science"}
    assert "calibration" in e["Keywords"].split(";")


def test_icon_files_are_what_make_icon_draws():
    mod = make_icon_module()
    assert (ICONS / "rigcal.svg").read_text(encoding="utf-8") == mod.svg_text()
    committed = cv2.imread(str(ICONS / "rigcal.png"), cv2.IMREAD_UNCHANGED)
    assert committed.shape == (256, 256, 4) and committed.dtype == np.uint8
    drawn = mod.render_png()
    # the same drawing; an OpenCV release may round an edge pixel differently
    diff = np.abs(committed.astype(int) - drawn.astype(int))
    assert diff.max() <= 3 and (diff > 0).mean() < 0.01


def test_icon_shape_transparent_corners_and_the_board_inside():
    png = cv2.imread(str(ICONS / "rigcal.png"), cv2.IMREAD_UNCHANGED)
    assert png[0, 0, 3] == 0 and png[255, 255, 3] == 0  # outside the rounded square
    assert png[128, 128, 3] == 255
    mod = make_icon_module()
    # the centre of every board square has the square's colour (dark or light)
    dark, light = (np.array(mod.hex_bgr(c)) for c in (mod.BOARD_DARK, mod.BOARD_LIGHT))
    for quad, is_dark in mod.board_cells():
        u, v = quad.mean(axis=0)
        pixel = png[int(v), int(u), :3].astype(int)
        assert np.abs(pixel - (dark if is_dark else light)).max() <= 2, (u, v, pixel)
    root = ET.fromstring((ICONS / "rigcal.svg").read_text(encoding="utf-8"))
    assert root.tag == "{http://www.w3.org/2000/svg}svg" and root.get("viewBox") == "0 0 256 256"
    polygons = root.findall("{http://www.w3.org/2000/svg}polygon")
    # the board outline plus its dark squares (10 of a 5 x 4 chessboard)
    assert len(polygons) == 1 + sum(d for _, d in mod.board_cells()) == 11
