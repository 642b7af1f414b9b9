"""Printable boards: a target at exact physical size on a page, as PDF, SVG or PNG.

The page holds the board (centred above the caption), a 100 mm scale bar to check the print, and
the target's description. Vector output (PDF, SVG) is in millimetres: the PDF draws in a user
space scaled to millimetres (1 mm = 72 / 25.4 pt), the SVG's viewBox is the page in millimetres.
PNG output is rasterised by exact area coverage at the chosen DPI and carries that DPI (pHYs).

Page coordinates: millimetres, origin at the page's top-left corner, x right, y down. Board point
(x, y) metres is at page ``board_origin_mm + 1000 * (x, y)``.

The PDF and SVG readers here read back what the writers write (for checks and tests), not
arbitrary files.
"""

from __future__ import annotations

import math
import re
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import FileFormatError, InputError
from .io.atomic import atomic_write_bytes
from .targets import (
    AprilGridTarget,
    BoardShapes,
    CharucoTarget,
    ChessboardTarget,
    CirclesTarget,
    Target,
    rasterise,
)

#: named page sizes (portrait width, height), millimetres
PAGES_MM: dict[str, tuple[float, float]] = {
    "A5": (148.0, 210.0),
    "A4": (210.0, 297.0),
    "A3": (297.0, 420.0),
    "A2": (420.0, 594.0),
    "A1": (594.0, 841.0),
    "A0": (841.0, 1189.0),
    "letter": (215.9, 279.4),
    "legal": (215.9, 355.6),
    "tabloid": (279.4, 431.8),
}

#: white border that printers cannot reach, millimetres
PRINTER_MARGIN_MM = 10.0
#: band under the board for the scale bar and two lines of text, millimetres
CAPTION_MM = 16.0
#: space between board and caption, millimetres
GAP_MM = 5.0
SCALE_BAR_MM = 100.0
SCALE_BAR_HEIGHT_MM = 3.0
TEXT_MM = 3.0  # height of a capital letter
#: smallest feature, in printer dots, that a print must resolve
MIN_DOTS = 3.0

MM_PER_PT = 25.4 / 72.0


class PrintLayoutError(InputError):
    """The board cannot be printed as asked (does not fit the page, too fine for the DPI)."""


@dataclass(frozen=True)
class Text:
    """A line of text: left end of its baseline at (x, y) mm, capital height ``size`` mm."""

    x: float
    y: float
    size: float
    text: str


@dataclass(frozen=True)
class PageDrawing:
    """A page: black ``rects`` (K, 4) ``[x0, y0, x1, y1]`` and ``discs`` (L, 3) ``[cx, cy, r]`` in
    page millimetres, texts, and where the board lies (``board_origin_mm`` (2,), ``board_mm``)."""

    size_mm: tuple[float, float]
    rects: np.ndarray
    discs: np.ndarray
    texts: tuple[Text, ...]
    board_origin_mm: np.ndarray
    board_mm: tuple[float, float]
    landscape: bool


def page_size_mm(page: str) -> tuple[float, float]:
    """Portrait (width, height) mm of a named page (A4, A3, letter, ...) or of ``WxH`` in mm."""
    key = {k.lower(): k for k in PAGES_MM}.get(page.strip().lower())
    if key:
        return PAGES_MM[key]
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*[xX]\s*(\d+(?:\.\d+)?)\s*(?:mm)?\s*", page)
    if not m:
        raise PrintLayoutError(
            f"page {page!r} is unknown; use one of {', '.join(PAGES_MM)} or WxH in millimetres (e.g. 500x700)"
        )
    w, h = float(m.group(1)), float(m.group(2))
    if not (w > 0 and h > 0):
        raise PrintLayoutError(f"page {page!r} must have a positive width and height in millimetres")
    return w, h


def smallest_feature_m(target: Target) -> tuple[float, str]:
    """The smallest printed detail of a target (metres) and what it is."""
    if isinstance(target, ChessboardTarget):
        return target.square, "square"
    if isinstance(target, CharucoTarget):
        import cv2

        cells = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, target.dictionary)).markerSize + 2
        return min(target.square, target.marker / cells), "marker cell"
    if isinstance(target, CirclesTarget):
        return min(target.diameter, target.spacing - target.diameter), "circle diameter or gap"
    if isinstance(target, AprilGridTarget):
        bit = target.tagSize / 10.0
        return (bit, "tag bit") if bit <= target.gap else (target.gap, "gap between tags")
    raise InputError(f"no print layout for {type(target).__name__}")


def check_resolution(target: Target, dpi: float) -> None:
    """Refuse a board whose smallest feature is below :data:`MIN_DOTS` printer dots at ``dpi``."""
    if not (math.isfinite(dpi) and dpi > 0):
        raise PrintLayoutError(f"dpi must be a positive number, got {dpi!r}")
    size, what = smallest_feature_m(target)
    dots = size / 0.0254 * dpi
    if dots < MIN_DOTS:
        need = math.ceil(MIN_DOTS * 0.0254 / size)
        raise PrintLayoutError(
            f"the smallest feature of {target.describe()}, a {what} of {size * 1000:.3f} mm, is "
            f"{dots:.2f} dots at {dpi:g} dpi; it must be at least {MIN_DOTS:g} dots: print at "
            f"{need} dpi or more, or make the board coarser"
        )


def layout(target: Target, page: str = "A4", *, dpi: float = 300.0) -> PageDrawing:
    """The page with the board centred above its caption (scale bar and description).

    Named pages are turned to landscape when the board fits only that way; ``WxH`` is kept as
    given. Raises :class:`PrintLayoutError` with the sizes when the board does not fit.
    """
    check_resolution(target, dpi)
    pw, ph = page_size_mm(page)
    bw, bh = (1000.0 * v for v in target.size_m())
    need_w = max(bw, SCALE_BAR_MM + 30.0) + 2 * PRINTER_MARGIN_MM
    need_h = bh + GAP_MM + CAPTION_MM + 2 * PRINTER_MARGIN_MM
    named = page.strip().lower() in {k.lower() for k in PAGES_MM}
    options = [(pw, ph, False)] + ([(ph, pw, True)] if named and pw != ph else [])
    fits = [o for o in options if need_w <= o[0] + 1e-9 and need_h <= o[1] + 1e-9]
    if not fits:
        turned = f" (landscape {ph:g} x {pw:g} mm)" if named else ""
        larger = [
            name for name, (a, b) in sorted(PAGES_MM.items(), key=lambda kv: kv[1][0] * kv[1][1])
            if (need_w <= a and need_h <= b) or (need_w <= b and need_h <= a)
        ]
        choice = f"--page {larger[0]}" if larger else f"--page {math.ceil(need_w)}x{math.ceil(need_h)}"
        raise PrintLayoutError(
            f"{target.describe()} is {bw:.1f} x {bh:.1f} mm; with {PRINTER_MARGIN_MM:g} mm margins and a "
            f"{GAP_MM + CAPTION_MM:g} mm caption it needs {need_w:.1f} x {need_h:.1f} mm, but page {page} is "
            f"{pw:g} x {ph:g} mm{turned}; choose a larger page ({choice}) or a smaller board"
        )
    w, h, landscape = fits[0]
    free_h = h - 2 * PRINTER_MARGIN_MM - GAP_MM - CAPTION_MM
    origin = np.array([(w - bw) / 2.0, PRINTER_MARGIN_MM + (free_h - bh) / 2.0])
    shapes = target.shapes()
    rects = [shapes.rects * 1000.0 + np.tile(origin, 2)]
    discs = shapes.discs * 1000.0 + np.array([origin[0], origin[1], 0.0])
    # caption: scale bar of ten 10 mm fields, alternately filled, in a thin frame
    x0 = (w - bw) / 2.0 if bw >= SCALE_BAR_MM + 30.0 else (w - SCALE_BAR_MM - 30.0) / 2.0
    y0 = origin[1] + bh + GAP_MM
    bar = [(x0 + 10.0 * k, y0, x0 + 10.0 * (k + 1), y0 + SCALE_BAR_HEIGHT_MM) for k in range(0, 10, 2)]
    line = 0.2
    y1 = y0 + SCALE_BAR_HEIGHT_MM
    for k in range(1, 10, 2):
        xa, xb = x0 + 10.0 * k, x0 + 10.0 * (k + 1)
        bar += [(xa, y0, xb, y0 + line), (xa, y1 - line, xb, y1)]
    bar.append((x0 + SCALE_BAR_MM, y0, x0 + SCALE_BAR_MM + line, y1))
    rects.append(np.asarray(bar, dtype=np.float64))
    texts = (
        Text(x0 + SCALE_BAR_MM + 3.0, y1, TEXT_MM, "100 mm"),
        Text(x0, y1 + 2.0 + TEXT_MM, TEXT_MM, target.describe()),
        Text(x0, y1 + 4.0 + 2 * TEXT_MM, TEXT_MM,
             f"{target.short_form()}  -  print at actual size (100 %); the bar must measure 100 mm"),
    )
    return PageDrawing(
        size_mm=(w, h), rects=np.concatenate(rects), discs=discs, texts=texts,
        board_origin_mm=origin, board_mm=(bw, bh), landscape=landscape,
    )


# ---------------------------------------------------------------------------------------------
# writers


def write(drawing: PageDrawing, path: Path, *, dpi: float = 300.0) -> None:
    """Write the page as PDF, SVG or PNG, chosen by the suffix of ``path``, atomically."""
    atomic_write_bytes(path, page_bytes(drawing, path, dpi=dpi))


def page_bytes(drawing: PageDrawing, path: Path, *, dpi: float = 300.0) -> bytes:
    """The bytes of the page as PDF, SVG or PNG, chosen by the suffix of ``path`` (not written)."""
    suffix = Path(path).suffix.lower()
    makers = {".pdf": lambda: pdf_bytes(drawing), ".svg": lambda: svg_bytes(drawing),
              ".png": lambda: png_bytes(rasterise_page(drawing, dpi), dpi)}
    if suffix not in makers:
        raise FileFormatError(f"{path}: the board is written as .pdf, .svg or .png, not {suffix or 'no suffix'}")
    return makers[suffix]()


def _num(v: float) -> str:
    """A PDF / SVG number: fixed point, at most 4 decimals (0.1 micrometre in mm)."""
    s = f"{v:.4f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


#: cubic Bezier control distance of a quarter circle, per radius (error 0.027 % of r)
_KAPPA = 4.0 * (math.sqrt(2.0) - 1.0) / 3.0


def _pdf_escape(text: str) -> str:
    text = text.encode("latin-1", "replace").decode("latin-1")
    return text.replace("\\", "\\\\").replace("(", "\\(").replace(")", "\\)")


def write_pdf(drawing: PageDrawing, path: Path) -> None:
    """Write the page as a PDF (:func:`pdf_bytes`), atomically."""
    atomic_write_bytes(path, pdf_bytes(drawing))


def pdf_bytes(drawing: PageDrawing) -> bytes:
    """A one-page PDF 1.4: vector rectangles and discs in a millimetre user space, Helvetica text."""
    w, h = drawing.size_mm
    k = 72.0 / 25.4
    ops = ["q", f"{k:.12f} 0 0 {-k:.12f} 0 {h * k:.6f} cm", "0 g"]
    for x0, y0, x1, y1 in drawing.rects:
        ops.append(f"{_num(x0)} {_num(y0)} {_num(x1 - x0)} {_num(y1 - y0)} re")
    if len(drawing.rects):
        ops.append("f")
    for cx, cy, r in drawing.discs:
        c = _KAPPA * r
        ops += [
            f"{_num(cx + r)} {_num(cy)} m",
            f"{_num(cx + r)} {_num(cy + c)} {_num(cx + c)} {_num(cy + r)} {_num(cx)} {_num(cy + r)} c",
            f"{_num(cx - c)} {_num(cy + r)} {_num(cx - r)} {_num(cy + c)} {_num(cx - r)} {_num(cy)} c",
            f"{_num(cx - r)} {_num(cy - c)} {_num(cx - c)} {_num(cy - r)} {_num(cx)} {_num(cy - r)} c",
            f"{_num(cx + c)} {_num(cy - r)} {_num(cx + r)} {_num(cy - c)} {_num(cx + r)} {_num(cy)} c",
            "h f",
        ]
    ops.append("Q")
    for t in drawing.texts:
        # Helvetica's capitals are 0.718 of the font size
        size_pt = t.size / 0.718 / MM_PER_PT
        ops.append(f"BT /F1 {size_pt:.3f} Tf {t.x / MM_PER_PT:.3f} {(h - t.y) / MM_PER_PT:.3f} Td "
                   f"({_pdf_escape(t.text)}) Tj ET")
    content = ("\n".join(ops) + "\n").encode("latin-1")
    objects = [
        b"<< /Type /Catalog /Pages 2 0 R >>",
        b"<< /Type /Pages /Kids [3 0 R] /Count 1 >>",
        (f"<< /Type /Page /Parent 2 0 R /MediaBox [0 0 {w * k:.4f} {h * k:.4f}] "
         f"/Resources << /Font << /F1 5 0 R >> >> /Contents 4 0 R >>").encode(),
        b"<< /Length " + str(len(content)).encode() + b" >>\nstream\n" + content + b"endstream",
        b"<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica /Encoding /WinAnsiEncoding >>",
    ]
    out = bytearray(b"%PDF-1.4\n%\xe2\xe3\xcf\xd3\n")
    offsets = []
    for i, body in enumerate(objects, start=1):
        offsets.append(len(out))
        out += f"{i} 0 obj\n".encode() + body + b"\nendobj\n"
    xref = len(out)
    out += f"xref\n0 {len(objects) + 1}\n0000000000 65535 f \n".encode()
    out += b"".join(f"{o:010d} 00000 n \n".encode() for o in offsets)
    out += f"trailer\n<< /Size {len(objects) + 1} /Root 1 0 R >>\nstartxref\n{xref}\n%%EOF\n".encode()
    return bytes(out)


def write_svg(drawing: PageDrawing, path: Path) -> None:
    """Write the page as an SVG (:func:`svg_bytes`), atomically."""
    atomic_write_bytes(path, svg_bytes(drawing))


def svg_bytes(drawing: PageDrawing) -> bytes:
    """An SVG page whose user unit is the millimetre (width and height in mm, viewBox in mm)."""
    from xml.sax.saxutils import escape

    w, h = drawing.size_mm
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" version="1.1" width="{_num(w)}mm" height="{_num(h)}mm" '
        f'viewBox="0 0 {_num(w)} {_num(h)}">',
        f'<rect x="0" y="0" width="{_num(w)}" height="{_num(h)}" fill="#ffffff"/>',
        '<g fill="#000000" shape-rendering="crispEdges">',
    ]
    for x0, y0, x1, y1 in drawing.rects:
        lines.append(f'<rect x="{_num(x0)}" y="{_num(y0)}" width="{_num(x1 - x0)}" height="{_num(y1 - y0)}"/>')
    lines.append("</g>")
    lines.append('<g fill="#000000">')
    for cx, cy, r in drawing.discs:
        lines.append(f'<circle cx="{_num(cx)}" cy="{_num(cy)}" r="{_num(r)}"/>')
    lines.append("</g>")
    for t in drawing.texts:
        lines.append(
            f'<text x="{_num(t.x)}" y="{_num(t.y)}" font-family="Helvetica, Arial, sans-serif" '
            f'font-size="{_num(t.size / 0.718)}" fill="#000000">{escape(t.text)}</text>'
        )
    lines.append("</svg>")
    return ("\n".join(lines) + "\n").encode("utf-8")


def rasterise_page(drawing: PageDrawing, dpi: float, *, texts: bool = True) -> np.ndarray:
    """The page (H, W) uint8 at ``dpi``: 255 paper, 0 ink; shapes by exact area coverage."""
    px_per_mm = dpi / 25.4
    w, h = drawing.size_mm
    cols, rows = round(w * px_per_mm), round(h * px_per_mm)
    if cols * rows > 300_000_000:
        raise PrintLayoutError(f"a {w:g} x {h:g} mm page at {dpi:g} dpi is {cols}x{rows} px; lower --dpi")
    shapes = BoardShapes(rects=drawing.rects / 1000.0, discs=drawing.discs / 1000.0)
    ink = rasterise(shapes, (rows, cols), px_per_mm * 1000.0, np.array([-0.5, -0.5]))
    image = np.rint(255.0 * (1.0 - ink)).astype(np.uint8)
    if texts:
        import cv2

        for t in drawing.texts:
            (_, cap), _ = cv2.getTextSize("H", cv2.FONT_HERSHEY_SIMPLEX, 1.0, 1)
            scale = t.size * px_per_mm / cap
            thickness = max(1, round(scale * 1.5))
            org = (round(t.x * px_per_mm), round(t.y * px_per_mm))
            cv2.putText(image, t.text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, 0, thickness, cv2.LINE_AA)
    return image


def write_png(drawing: PageDrawing, path: Path, dpi: float) -> None:
    """The page rasterised at ``dpi`` as an 8-bit grey PNG that records its DPI (pHYs)."""
    atomic_write_bytes(path, png_bytes(rasterise_page(drawing, dpi), dpi))


def png_bytes(image: np.ndarray, dpi: float) -> bytes:
    """PNG of a (H, W) uint8 grey image with its resolution in a pHYs chunk (pixels per metre)."""
    rows, cols = image.shape

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    raw = np.column_stack([np.zeros(rows, np.uint8), np.ascontiguousarray(image, dtype=np.uint8)]).tobytes()
    ppm = round(dpi / 0.0254)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", cols, rows, 8, 0, 0, 0, 0))
        + chunk(b"pHYs", struct.pack(">IIB", ppm, ppm, 1))
        + chunk(b"IDAT", zlib.compress(raw, 6))
        + chunk(b"IEND", b"")
    )


# ---------------------------------------------------------------------------------------------
# readers of our own output


@dataclass(frozen=True)
class VectorPage:
    """What a PDF or SVG written here holds: page size, rectangles and discs, millimetres."""

    size_mm: tuple[float, float]
    rects: np.ndarray
    discs: np.ndarray

    def drawing(self) -> PageDrawing:
        """As a :class:`PageDrawing` without texts, to rasterise with :func:`rasterise_page`."""
        return PageDrawing(self.size_mm, self.rects, self.discs, (), np.zeros(2), (0.0, 0.0), False)


def read_pdf(path: Path) -> VectorPage:
    """The MediaBox (as mm) and the filled shapes of a PDF written by :func:`write_pdf`."""
    data = path.read_bytes()
    box = re.search(rb"/MediaBox\s*\[\s*([-\d.]+)\s+([-\d.]+)\s+([-\d.]+)\s+([-\d.]+)\s*\]", data)
    stream = re.search(rb"stream\n(.*?)endstream", data, re.S)
    if not (box and stream):
        raise FileFormatError(f"{path}: not a board PDF written by rigcal (no MediaBox or content stream)")
    x0, y0, x1, y1 = (float(v) for v in box.groups())
    size = ((x1 - x0) * MM_PER_PT, (y1 - y0) * MM_PER_PT)
    text = stream.group(1).decode("latin-1")
    cm = re.search(r"^([-\d.]+) 0 0 ([-\d.]+) 0 ([-\d.]+) cm$", text, re.M)
    if not cm:
        raise FileFormatError(f"{path}: no millimetre user space (cm) in the content stream")
    scale = float(cm.group(1))
    if not math.isclose(scale * 25.4 / 72.0, 1.0, rel_tol=1e-9):
        raise FileFormatError(f"{path}: user space is not millimetres (scale {scale})")
    rects = [
        (float(a), float(b), float(a) + float(c), float(b) + float(d))
        for a, b, c, d in re.findall(r"^([-\d.]+) ([-\d.]+) ([-\d.]+) ([-\d.]+) re$", text, re.M)
    ]
    discs = []
    for m in re.finditer(r"^([-\d.]+) ([-\d.]+) m\n((?:.* c\n){4})h f$", text, re.M):
        ends = [tuple(map(float, ln.split()[4:6])) for ln in m.group(3).strip().split("\n")]
        pts = np.array(ends)
        centre = pts.mean(axis=0)
        discs.append((centre[0], centre[1], float(np.linalg.norm(pts - centre, axis=1).mean())))
    return VectorPage(size, np.asarray(rects, float).reshape(-1, 4), np.asarray(discs, float).reshape(-1, 3))


def read_svg(path: Path) -> VectorPage:
    """Page size (mm) and the black shapes of an SVG written by :func:`write_svg`."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(path.read_text(encoding="utf-8"))
    except (OSError, ET.ParseError) as e:
        raise FileFormatError(f"{path}: not readable SVG: {e}") from e
    vb = [float(v) for v in root.attrib.get("viewBox", "").split()]
    width = root.attrib.get("width", "")
    if len(vb) != 4 or not width.endswith("mm") or not math.isclose(float(width[:-2]), vb[2], rel_tol=1e-9):
        raise FileFormatError(f"{path}: the SVG's user unit is not the millimetre")
    ns = "{http://www.w3.org/2000/svg}"
    rects, discs = [], []
    for group in root.iter(f"{ns}g"):
        for e in group:
            if e.tag == f"{ns}rect":
                x, y = float(e.attrib["x"]), float(e.attrib["y"])
                rects.append((x, y, x + float(e.attrib["width"]), y + float(e.attrib["height"])))
            elif e.tag == f"{ns}circle":
                discs.append((float(e.attrib["cx"]), float(e.attrib["cy"]), float(e.attrib["r"])))
    return VectorPage((vb[2], vb[3]), np.asarray(rects, float).reshape(-1, 4), np.asarray(discs, float).reshape(-1, 3))


__all__ = [
    "PAGES_MM",
    "PageDrawing",
    "PrintLayoutError",
    "Text",
    "VectorPage",
    "check_resolution",
    "layout",
    "page_size_mm",
    "png_bytes",
    "rasterise_page",
    "read_pdf",
    "read_svg",
    "smallest_feature_m",
    "write",
    "write_pdf",
    "write_png",
    "write_svg",
]
