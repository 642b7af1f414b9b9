"""The udev rules: well-formed, and giving the right group to the right devices.

A small evaluator applies the rules file to described devices the way udev does for the keys it
uses (match keys on the device, "S" keys on one device of its parent chain, GOTO/LABEL, GROUP,
MODE, TAG and ENV assignments), so that each test states a device and the access it must get.
"""

from __future__ import annotations

import fnmatch
import re
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
RULES = REPO / "packaging" / "udev" / "70-rigcal.rules"

PAIR = re.compile(r'\s*([A-Z_]+)(?:\{([^}]+)\})?\s*(==|!=|\+=|-=|:=|=)\s*"([^"]*)"\s*(,|$)')
MATCH_KEYS = {"ACTION", "SUBSYSTEM", "KERNEL", "SUBSYSTEMS", "ATTRS", "ATTR", "KERNELS", "ENV"}
ASSIGN_KEYS = {"GROUP", "MODE", "TAG", "GOTO", "LABEL", "SYMLINK", "OWNER", "ENV"}
#: keys that udev takes as a match with ==/!= and as an assignment with =
BOTH_KEYS = {"ENV"}
PARENT_KEYS = {"SUBSYSTEMS", "ATTRS", "KERNELS"}


@dataclass
class Device:
    """A device event: the node's subsystem, the action, and its parents (subsystem, attributes)."""

    subsystem: str
    action: str = "add"
    parents: list[tuple[str, dict[str, str]]] = field(default_factory=list)


def usb_tty(vid: str, pid: str, manufacturer: str = "", action: str = "add", serial: str = "A6008isP") -> Device:
    """A ttyUSB/ttyACM node below a USB interface below the USB device with ``vid:pid``."""
    usb = {"idVendor": vid, "idProduct": pid, "manufacturer": manufacturer, "serial": serial}
    return Device("tty", action, [("usb-serial", {}), ("usb", {"bInterfaceNumber": "00"}), ("usb", usb)])


def parse(text: str) -> list[list[tuple[str, str | None, str, str]]]:
    """The rules as lists of (key, attribute, operator, value); raises on a malformed line."""
    rules = []
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        pos, pairs = 0, []
        while pos < len(line):
            m = PAIR.match(line, pos)
            if not m:
                raise AssertionError(f"{RULES.name}:{number}: cannot parse from column {pos + 1}: {line[pos:]!r}")
            key, attr, op, value, _ = m.groups()
            if key not in MATCH_KEYS | ASSIGN_KEYS:
                raise AssertionError(f"{RULES.name}:{number}: unknown key {key}")
            if key in MATCH_KEYS - BOTH_KEYS and op not in ("==", "!="):
                raise AssertionError(f"{RULES.name}:{number}: match key {key} with assignment {op}")
            if key in ASSIGN_KEYS - BOTH_KEYS and op in ("==", "!="):
                raise AssertionError(f"{RULES.name}:{number}: assignment key {key} with comparison {op}")
            pairs.append((key, attr, op, value))
            pos = m.end()
        rules.append(pairs)
    return rules


def _matches(pattern: str, value: str) -> bool:
    return any(fnmatch.fnmatchcase(value, p) for p in pattern.split("|"))


def _on(node: tuple[str, dict[str, str]], keys: list) -> bool:
    """Whether one device of the parent chain satisfies every "S" key of a rule."""
    sub, attrs = node
    for k, attr, op, v in keys:
        got = sub if k == "SUBSYSTEMS" else attrs.get(attr or "")
        if got is None or _matches(v, got) != (op == "=="):
            return False
    return True


def apply(rules: list, dev: Device) -> dict[str, object]:
    """GROUP, MODE, TAGs, ENV properties and SYMLINKs that the rules give ``dev``."""
    out: dict[str, object] = {"GROUP": None, "MODE": None, "TAG": set(), "ENV": {}, "SYMLINK": set()}
    labels = {r[0][3]: i for i, r in enumerate(rules) if r[0][0] == "LABEL"}
    i = 0
    while i < len(rules):
        rule = rules[i]
        i += 1
        own = [p for p in rule if p[0] in MATCH_KEYS - PARENT_KEYS and p[2] in ("==", "!=")]
        parent = [p for p in rule if p[0] in PARENT_KEYS]
        value_of = {"ACTION": dev.action, "SUBSYSTEM": dev.subsystem}
        env = out["ENV"]
        if not all(_matches(v, env.get(a, "") if k == "ENV" else value_of.get(k, "")) == (op == "==")
                   for k, a, op, v in own):
            continue
        if parent and not any(_on(node, parent) for node in [(dev.subsystem, {}), *dev.parents]):
            continue
        for k, attr, op, v in rule:
            if k == "GOTO":
                i = labels[v] + 1
            elif k in ("GROUP", "MODE"):
                out[k] = v
            elif k == "TAG" and op == "+=":
                out["TAG"].add(v)
            elif k == "ENV" and op == "=":
                out["ENV"][attr] = v
            elif k == "SYMLINK" and op == "+=":
                out["SYMLINK"].add(v)
    return out


def rules() -> list:
    return parse(RULES.read_text(encoding="utf-8"))


def test_rules_parse_and_every_goto_has_its_label():
    r = rules()
    labels = [p[3] for rule in r for p in rule if p[0] == "LABEL"]
    gotos = [p[3] for rule in r for p in rule if p[0] == "GOTO"]
    assert gotos and set(gotos) <= set(labels) and len(labels) == len(set(labels))
    # every rule that grants access grants read-write to the group only, never to everyone
    grants = [rule for rule in r if any(p[0] == "GROUP" for p in rule)]
    assert len(grants) >= 10
    for rule in grants:
        assert ("MODE", None, "=", "0660") in rule, rule
    # named before 73-seat-late.rules, which turns the uaccess tag into the seat user's access
    assert int(RULES.name.split("-")[0]) < 73


def test_cameras_go_to_the_video_group():
    for subsystem in ("video4linux", "media"):
        got = apply(rules(), Device(subsystem, parents=[("usb", {"idVendor": "046d", "idProduct": "0825"})]))
        assert got["GROUP"] == "video" and got["MODE"] == "0660" and "uaccess" in got["TAG"]


GRBL_ADAPTERS = [("1a86", "7523"), ("0403", "6001"), ("0403", "6015"), ("2341", "0043"), ("2341", "0042"),
                 ("2341", "8036"), ("1a86", "55d4"), ("10c4", "ea60"), ("2a03", "0043")]


def test_grbl_adapters_go_to_the_plugdev_group_only():
    for vid, pid in GRBL_ADAPTERS:
        got = apply(rules(), usb_tty(vid, pid))
        assert (got["GROUP"], got["MODE"]) == ("plugdev", "0660"), f"{vid}:{pid} -> {got}"
        # no access for whoever sits at the seat: only plugdev members drive a stage
        assert got["TAG"] == set(), f"{vid}:{pid} -> {got}"


def test_modemmanager_leaves_the_motion_controllers_alone():
    for vid, pid in GRBL_ADAPTERS:
        assert apply(rules(), usb_tty(vid, pid))["ENV"] == {"ID_MM_DEVICE_IGNORE": "1"}, f"{vid}:{pid}"
    zaber = apply(rules(), usb_tty("ffff", "0001", manufacturer="Zaber Technologies Inc."))
    assert zaber["ENV"] == {"ID_MM_DEVICE_IGNORE": "1"}
    # a modem on another adapter is still ModemManager's
    assert apply(rules(), usb_tty("067b", "2303"))["ENV"] == {}


def test_zaber_devices_go_to_the_plugdev_group():
    # an FTDI bridge under a product id of its own, and a unit under any other vendor id
    for vid, pid in [("0403", "f001"), ("ffff", "0001")]:
        got = apply(rules(), usb_tty(vid, pid, manufacturer="Zaber Technologies Inc."))
        assert got["GROUP"] == "plugdev" and got["TAG"] == set(), f"{vid}:{pid} -> {got}"


def test_no_serial_adapter_carries_the_uaccess_tag():
    for rule in rules():
        if ("GROUP", None, "=", "plugdev") in rule:
            assert not any(p[0] == "TAG" for p in rule), rule


def test_the_documented_serial_number_rule_matches_one_controller_only():
    text = RULES.read_text(encoding="utf-8")
    example = [line.removeprefix("#").strip() for line in text.splitlines()
               if line.startswith("#") and 'ATTRS{serial}==' in line]
    assert len(example) == 1, "one example rule that matches by serial number"
    rule = parse(example[0] + "\n")
    mine = apply(rule, usb_tty("0403", "6001", serial="A6008isP"))
    assert (mine["GROUP"], mine["MODE"], mine["TAG"]) == ("plugdev", "0660", set())
    assert mine["ENV"] == {"ID_MM_DEVICE_IGNORE": "1"} and mine["SYMLINK"] == {"rigcal-turntable"}
    # the same adapter model on the neighbour's bench
    assert apply(rule, usb_tty("0403", "6001", serial="FT9XQ2LB"))["GROUP"] is None


def test_other_devices_are_left_alone():
    # a Prolific adapter, a CH340's USB device node (not its tty), a keyboard, a removal
    assert apply(rules(), usb_tty("067b", "2303"))["GROUP"] is None
    ch340 = [("usb", {"idVendor": "1a86", "idProduct": "7523"})]
    keyboard = [("usb", {"idVendor": "046d", "idProduct": "c31c"})]
    assert apply(rules(), Device("usb", parents=ch340))["GROUP"] is None
    assert apply(rules(), Device("input", parents=keyboard))["GROUP"] is None
    assert apply(rules(), usb_tty("1a86", "7523", action="remove"))["GROUP"] is None


def test_evaluator_honours_negation_and_one_parent_for_all_s_keys():
    # vendor on one parent and product on another must not match one rule
    text = 'SUBSYSTEMS=="usb", ATTRS{idVendor}=="1a86", ATTRS{idProduct}=="7523", GROUP="plugdev"\n'
    split = Device("tty", parents=[("usb", {"idVendor": "1a86"}), ("usb", {"idProduct": "7523"})])
    assert apply(parse(text), split)["GROUP"] is None
    assert apply(parse(text), usb_tty("1a86", "7523"))["GROUP"] == "plugdev"
    assert apply(parse('SUBSYSTEM!="tty", GROUP="video"\n'), usb_tty("1a86", "7523"))["GROUP"] is None
    # ENV as an assignment, then as a match on what was assigned
    two = 'SUBSYSTEM=="tty", ENV{ID_MM_DEVICE_IGNORE}="1"\nENV{ID_MM_DEVICE_IGNORE}=="1", GROUP="plugdev"\n'
    assert apply(parse(two), usb_tty("1a86", "7523"))["GROUP"] == "plugdev"
    assert apply(parse(two.splitlines()[1] + "\n"), usb_tty("1a86", "7523"))["GROUP"] is None
