"""The YAML and JSON budgets every reader goes through: refused before anything is built, in one line."""

from __future__ import annotations

import time

import pytest

from rigcal.calib.errors import FileFormatError
from rigcal.calib.io.yamlsafe import MAX_DEPTH, load_json, load_yaml, load_yaml_lines

BOMB = ("a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n"
        + "".join(f"{c}: &{c} [{', '.join([f'*{p}'] * 9)}]\n" for p, c in zip("abcdefgh", "bcdefghi")))


def _refused(text: str, source: str = "f.yaml") -> str:
    # a hang guard (the unguarded parser took minutes): this process's CPU time, which a loaded
    # machine's other work does not add to
    t0 = time.process_time()
    with pytest.raises(FileFormatError) as e:
        load_yaml(text, source)
    assert time.process_time() - t0 < 2.0
    assert "\n" not in str(e.value), str(e.value)
    return str(e.value)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (BOMB, "f.yaml: line 1: a: YAML anchors and aliases (&a / *a) are not allowed in rigcal's files"),
        ("x:\n  - " + "[" * 5000 + "]" * 5000, "f.yaml: line 2: x: nested more than 64 levels deep"),
        ("x: " + "{a: " * 5000 + "1" + "}" * 5000, "f.yaml: line 1: ...a.a.a.a.a.a.a.a.a.a.a.a.a.a.a.a.a.a.a.a.a.a"),
        ("a: " + "12" * 2500, "f.yaml: line 1: a: an integer of 5000 digits; at most 100 are allowed"),
        ("a: 1\nb: \"x\x00\"\n", "f.yaml: line 2: a NUL byte; this is not a text file"),
        ("a: \"\\x07bell\"", "f.yaml: line 1: a: control character U+0007 in a value; remove it"),
        ("a: \x1b[0m", "f.yaml: line 1: character #x001b is not allowed in YAML"),
        ("{[1, 2]: 3}", "f.yaml: line 1: top level: a key that is a list or mapping"),
        ("a: !!python/name:os.system x", "f.yaml: line 1: a: the YAML tag tag:yaml.org,2002:python/name:os.system"),
        ("a: !!binary aGVsbG8=", "f.yaml: line 1: a: the YAML tag tag:yaml.org,2002:binary is not allowed"),
        ("a: 1\nb: 2001-02-30\n", "f.yaml: line 2: '2001-02-30' cannot be read (day is out of range for month)"),
        ("a: [1, 2\nb: 3\n", "f.yaml: line 2, column 2: not valid YAML (while parsing a flow sequence: expected ','"),
        ("a: b: c", "f.yaml: line 1, column 5: not valid YAML (mapping values are not allowed here)"),
        ("a: 'x\n", "f.yaml: line 2, column 1: not valid YAML (while scanning a quoted scalar: found unexpected end"),
    ],
)
def test_hostile_yaml_is_refused_in_one_line_naming_file_line_and_key(text, message):
    msg = _refused(text)
    assert msg.startswith(message), msg


def test_a_long_scalar_is_refused_and_plain_files_read():
    assert _refused("a: '" + "x" * (1024 * 1024 + 1) + "'").endswith(
        "a: a value of 1048577 characters is longer than the 1048576 allowed")
    assert load_yaml("a: {b: [1, 2.5, x, null, true]}\n'1': !!str 2\n", "f") == {
        "a": {"b": [1, 2.5, "x", None, True]}, "1": "2"}
    deep = "[" * (MAX_DEPTH - 1) + "]" * (MAX_DEPTH - 1)
    assert load_yaml(deep, "f") is not None  # 63 levels is within the budget


def test_load_yaml_lines_keeps_lines_and_refuses_a_repeated_key():
    value, lines = load_yaml_lines("a: 1\nb:\n  - x\n  - {c: 2}\n", "f")
    assert value == {"a": 1, "b": ["x", {"c": 2}]}
    assert lines[("b", 1, "c")] == 4 and lines[("a",)] == 1 and lines[()] == 1
    with pytest.raises(FileFormatError, match=r"^f: line 3: key 'a' appears twice$"):
        load_yaml_lines("a: 1\nb: 2\na: 3\n", "f")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[" * 5000 + "]" * 5000, "f.json: nested more than 64 levels deep"),
        ('{"a": ' + "9" * 5000 + "}", "f.json: an integer of 5000 digits; at most 100 are allowed"),
        ('{"a": NaN}', "f.json: NaN is not a number this file may hold"),
        ('{"a": [1, 2', "f.json: line 1, column 12: not valid JSON (Expecting ',' delimiter)"),
        ('{"a": "[[[["}', None),  # brackets inside strings do not count towards the depth
    ],
)
def test_json_budgets(text, message):
    if message is None:
        assert load_json(text, "f.json") == {"a": "[[[["}
        return
    with pytest.raises(FileFormatError) as e:
        load_json(text, "f.json")
    assert str(e.value) == message


def test_every_yaml_reader_refuses_a_bomb_and_deep_nesting_in_one_line(tmp_path):
    # today: calibration files refused aliases, targets, plans and sessions did not; PyYAML's own
    # messages (4-7 lines) went through
    from rigcal.calib.io.calibration_yaml import read_calibration
    from rigcal.calib.io.formats import read_any
    from rigcal.calib.io.kalibr import read_kalibr
    from rigcal.calib.io.opencv_yaml import read_opencv
    from rigcal.calib.io.ros_camera_info import read_ros
    from rigcal.calib.targets import load_target

    readers = {"calibration": read_calibration, "any": read_any, "kalibr": read_kalibr, "opencv": read_opencv,
               "ros": read_ros, "target": load_target}
    for content, what in [(BOMB, "anchors and aliases"), ("a: " + "[" * 5000, "nested more than 64 levels deep"),
                          ("a: [1,\n", "not valid YAML"), ("a:\n  rows: " + "7" * 200, "an integer of 200 digits")]:
        path = tmp_path / "f.yaml"
        path.write_text(content)
        for name, read in readers.items():
            with pytest.raises(FileFormatError) as e:
                read(path)
            assert what in str(e.value) and "\n" not in str(e.value), (name, str(e.value))
    # OpenCV's FileStorage text keeps the same budgets after its directive and tags are dropped
    path.write_text("%YAML:1.0\n---\nimage_width: " + "7" * 200 + "\ncamera_matrix: !!opencv-matrix\n  rows: 3\n")
    with pytest.raises(FileFormatError, match=r"f\.yaml: line 3: image_width: an integer of 200 digits"):
        read_opencv(path)


def test_json_calibrations_refuse_deep_nesting_and_huge_integers_in_one_line(tmp_path):
    # today: RecursionError from json.loads in the format detection and in read_json
    from rigcal.calib.io.formats import read_any
    from rigcal.calib.io.json_format import read_json

    path = tmp_path / "c.json"
    path.write_text('{"schema_version": ' + "[" * 5000 + "]" * 5000 + "}")
    for read in (read_json, read_any):
        with pytest.raises(FileFormatError) as e:
            read(path)
        assert str(e.value).endswith("nested more than 64 levels deep"), str(e.value)
    path.write_text('{"schema_version": ' + "1" * 4000 + "}")
    with pytest.raises(FileFormatError) as e:
        read_json(path)
    assert str(e.value) == f"{path}: an integer of 4000 digits; at most 100 are allowed"
