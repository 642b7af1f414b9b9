"""``rigcal target``: a printable calibration board at exact size, and its target YAML beside it.

``rigcal target --type charuco|chessboard|circles|circles-asymmetric|aprilgrid ... --out
board.pdf|board.svg|board.png [--page A4|A3|letter|WxH] [--dpi N]``, or ``--target SPEC`` with a
short form (``charuco:11x8:0.030:0.022:DICT_5X5_100``) or a target YAML, Kalibr's ``target.yaml``
included. The YAML written beside the board (``board.yaml``) is what ``--target`` and calibration
read back; for an aprilgrid it is Kalibr's own format, which both tools read.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rigcal.calib.targets import Target

TYPES = ("charuco", "chessboard", "circles", "circles-asymmetric", "aprilgrid")


#: shown at the end of ``rigcal target --help``
EXAMPLES = (
    "rigcal target --target chessboard:10x7:0.030 --out board.pdf",
    "rigcal target --type charuco --squares 8x6 --square 0.030 --marker 0.022 --out board.svg",
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    what = p.add_argument_group("the board (either --target, or --type and its sizes)")
    what.add_argument("--target", metavar="SPEC|FILE",
                      help="short form such as chessboard:10x7:0.030, or a target YAML (Kalibr's too)")
    what.add_argument("--type", choices=TYPES, help="board type")
    what.add_argument("--squares", metavar="AxD", help="chessboard, charuco: squares across x down (counted)")
    what.add_argument("--square", type=float, metavar="M", help="chessboard, charuco: square side, metres")
    what.add_argument("--marker", type=float, metavar="M", help="charuco: marker side, metres")
    what.add_argument("--dictionary", default="DICT_5X5_100", metavar="NAME|N",
                      help="charuco: OpenCV dictionary name or number (default DICT_5X5_100)")
    what.add_argument("--legacy", action="store_true", help="charuco: the layout of OpenCV before 4.6")
    what.add_argument("--points", metavar="CxR", help="circle grids: points in a row x rows")
    what.add_argument("--spacing", type=float, metavar="M", help="circle grids: spacing, metres")
    what.add_argument("--diameter", type=float, metavar="M", help="circle grids: diameter, metres (spacing / 2)")
    what.add_argument("--tags", metavar="CxR", help="aprilgrid: tagCols x tagRows")
    what.add_argument("--tag-size", type=float, metavar="M", help="aprilgrid: tagSize, metres")
    what.add_argument("--tag-spacing", type=float, default=0.3, metavar="R",
                      help="aprilgrid: tagSpacing, gap / tagSize (default 0.3)")
    out = p.add_argument_group("the print")
    out.add_argument("--out", "-o", required=True, metavar="FILE", help="board.pdf, board.svg or board.png")
    out.add_argument("--page", default="A4", help="A5..A0, letter, legal, tabloid, or WxH in mm (default A4)")
    out.add_argument("--dpi", type=float, default=300.0,
                     help="printer resolution: PNG pixels per inch, and the check of the finest detail (300)")


def _pair(text: str | None, option: str) -> list[int]:
    import re

    from rigcal.calib.errors import TargetSpecError

    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text or "")
    if not m:
        raise TargetSpecError(f"{option} must be COUNTxCOUNT such as 11x8, got {text!r}")
    return [int(m.group(1)), int(m.group(2))]


def target_from_args(args: argparse.Namespace) -> Target:
    """The target that the options describe."""
    from rigcal.calib.errors import TargetSpecError
    from rigcal.calib.targets import Target, load_target

    if args.target and args.type:
        raise TargetSpecError("give either --target or --type with its sizes, not both")
    if args.target:
        return load_target(args.target)
    if not args.type:
        raise TargetSpecError("say which board: --type charuco|chessboard|circles|circles-asymmetric|aprilgrid, "
                              "or --target SPEC")
    need = {
        "chessboard": ("squares", "square"),
        "charuco": ("squares", "square", "marker"),
        "circles": ("points", "spacing"),
        "circles-asymmetric": ("points", "spacing"),
        "aprilgrid": ("tags", "tag_size"),
    }[args.type]
    missing = ["--" + k.replace("_", "-") for k in need if getattr(args, k) is None]
    if missing:
        raise TargetSpecError(f"a {args.type} board needs {', '.join(missing)}")
    d: dict = {"type": args.type}
    if args.type in ("chessboard", "charuco"):
        d.update(squares=_pair(args.squares, "--squares"), square=args.square)
    if args.type == "charuco":
        d.update(marker=args.marker, dictionary=_dictionary(args.dictionary), legacy=bool(args.legacy))
    if args.type.startswith("circles"):
        d.update(points=_pair(args.points, "--points"), spacing=args.spacing)
        if args.diameter is not None:
            d["diameter"] = args.diameter
    if args.type == "aprilgrid":
        cols, rows = _pair(args.tags, "--tags")
        d.update(tagCols=cols, tagRows=rows, tagSize=args.tag_size, tagSpacing=args.tag_spacing)
    return Target.from_dict(d, source="options")


def _dictionary(text: str) -> str:
    from rigcal.calib.targets import dictionary_name

    return dictionary_name(text)


def run(args: argparse.Namespace) -> int:

    import yaml

    from rigcal.app.cli import emit
    from rigcal.calib import board_print
    from rigcal.calib.errors import FileFormatError
    from rigcal.calib.io.atomic import atomic_write_set, check_output_file
    from rigcal.calib.targets import AprilGridTarget

    target = target_from_args(args)
    out = check_output_file(args.out)
    if out.suffix.lower() not in (".pdf", ".svg", ".png"):
        raise FileFormatError(f"--out {out}: write the board as .pdf, .svg or .png")
    yaml_path = check_output_file(out.with_suffix(".yaml"), "--out (its target YAML)")
    drawing = board_print.layout(target, args.page, dpi=args.dpi)
    if not out.parent.is_dir():
        raise FileFormatError(f"--out {out}: folder {out.parent} does not exist; create it first")
    spec = target.to_kalibr() if isinstance(target, AprilGridTarget) else target.to_dict()
    page = f"{drawing.size_mm[0]:g} x {drawing.size_mm[1]:g} mm"
    header = f"# {target.describe()}\n# printed as {out.name} on a {page} page\n"
    # the board and its YAML belong together: both are written, or neither
    atomic_write_set({out: board_print.page_bytes(drawing, out, dpi=args.dpi),
                      yaml_path: header + yaml.safe_dump(spec, sort_keys=False)}, "the board")
    summary = {
        "ok": True,
        "out": str(out),
        "yaml": str(yaml_path),
        "target": target.to_dict(),
        "short_form": target.short_form(),
        "page_mm": list(drawing.size_mm),
        "landscape": drawing.landscape,
        "board_mm": list(drawing.board_mm),
        "board_origin_mm": drawing.board_origin_mm.tolist(),
        "dpi": args.dpi,
        "points": target.n_points,
    }
    orient = "landscape" if drawing.landscape else "portrait"
    human = (
        f"wrote {out} ({target.describe()}; board {drawing.board_mm[0]:.1f} x {drawing.board_mm[1]:.1f} mm "
        f"on a {page} page, {orient})\n"
        f"wrote {yaml_path}\n"
        "print at actual size (100 %, no fit-to-page) and check that the scale bar measures 100 mm"
    )
    emit(args, summary, human)
    return 0
