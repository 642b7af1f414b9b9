"""The PyInstaller spec: what it collects, what it leaves out, and that nothing left out is needed.

The bundle build itself is slow and runs in ``make package`` (packaging/smoke_test.sh); these tests
read the spec without running PyInstaller's analysis.
"""

from __future__ import annotations

import ast
import importlib.util
import mmap
import struct
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SPEC = REPO / "packaging" / "rigcal.spec"
FOLDERS = {"rigcal.app": REPO / "app", "rigcal.calib": REPO / "calib", "rigcal.drivers": REPO / "drivers"}
CONSTANTS = {"PACKAGES", "QT_UNUSED", "EXCLUDES", "DROP_BINARIES", "DROP_PLACES", "DROP_MODULES"}


def spec_namespace() -> dict:
    """The spec's constants and its ``_dropped`` function, executed alone (no PyInstaller)."""
    tree = ast.parse(SPEC.read_text(encoding="utf-8"), filename=str(SPEC))
    nodes = []
    for n in tree.body:
        if isinstance(n, ast.Assign) and {t.id for t in n.targets if isinstance(t, ast.Name)} & CONSTANTS:
            nodes.append(n)
        elif isinstance(n, ast.AugAssign) and isinstance(n.target, ast.Name) and n.target.id in CONSTANTS:
            nodes.append(n)
        elif isinstance(n, ast.FunctionDef) and n.name == "_dropped":
            nodes.append(n)
    ns: dict = {"Path": Path}
    exec(compile(ast.Module(body=nodes, type_ignores=[]), str(SPEC), "exec"), ns)
    return ns


def spec_call_keywords(name: str) -> dict[str, object]:
    """The literal keyword arguments of the spec's call of ``name`` (EXE, COLLECT, ...)."""
    tree = ast.parse(SPEC.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == name:
            return {k.arg: ast.literal_eval(k.value) for k in node.keywords
                    if isinstance(k.value, ast.Constant)}
    raise AssertionError(f"the spec does not call {name}")


def source_modules() -> set[str]:
    """Every module of the three rigcal packages, by import name, from the source folders."""
    found = set()
    for name, folder in FOLDERS.items():
        for py in folder.rglob("*.py"):
            rel = py.relative_to(folder).with_suffix("")
            parts = list(rel.parts[:-1]) if rel.name == "__init__" else list(rel.parts)
            found.add(".".join([name, *parts]))
    return found


def imported_modules() -> set[str]:
    """The absolute module names that rigcal's source imports (``import x.y`` / ``from x.y import z``)."""
    names = set()
    for folder in FOLDERS.values():
        for py in folder.rglob("*.py"):
            for node in ast.walk(ast.parse(py.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Import):
                    names.update(a.name for a in node.names)
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names.add(node.module)
                    names.update(f"{node.module}.{a.name}" for a in node.names)
    return names


def elf_needed(path: Path) -> list[str]:
    """The DT_NEEDED entries (linked libraries) of an ELF64 little-endian file."""
    with path.open("rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
        if data[:4] != b"\x7fELF" or data[4] != 2 or data[5] != 1:
            raise ValueError(f"{path} is not an ELF64 little-endian file")
        shoff = struct.unpack_from("<Q", data, 0x28)[0]
        shentsize, shnum = struct.unpack_from("<HH", data, 0x3A)
        # (name, type, flags, addr, offset, size, link, info, addralign, entsize)
        sections = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize) for i in range(shnum)]
        needed = []
        for s in sections:
            if s[1] != 6:  # SHT_DYNAMIC
                continue
            strtab_offset = sections[s[6]][4]
            for off in range(s[4], s[4] + s[5], 16):
                tag, val = struct.unpack_from("<qQ", data, off)
                if tag == 0:
                    break
                if tag == 1:  # DT_NEEDED
                    start = strtab_offset + val
                    needed.append(bytes(data[start:data.find(b"\0", start)]).decode())
        return needed


def site_folder(package: str) -> Path:
    spec = importlib.util.find_spec(package)
    assert spec is not None and spec.submodule_search_locations, f"{package} is not installed"
    return Path(next(iter(spec.submodule_search_locations)))


def test_spec_builds_a_one_folder_console_program_named_rigcal():
    exe = spec_call_keywords("EXE")
    assert exe["name"] == "rigcal" and exe["console"] is True and exe["exclude_binaries"] is True
    assert spec_call_keywords("COLLECT")["name"] == "rigcal"
    entry = REPO / "packaging" / "rigcal_main.py"
    tree = ast.parse(entry.read_text(encoding="utf-8"))
    calls = {ast.unparse(n.func) for n in ast.walk(tree) if isinstance(n, ast.Call)}
    # the forkserver helper of the GUI's device host needs freeze_support before anything else
    assert {"multiprocessing.freeze_support", "main", "sys.exit"} <= calls
    assert spec_namespace()["PACKAGES"] == ("rigcal.app", "rigcal.calib", "rigcal.drivers")


def test_every_source_module_is_a_hidden_import():
    # the spec's HIDDEN list, computed as the spec computes it
    from PyInstaller.utils.hooks import collect_submodules

    hidden = {m for p in spec_namespace()["PACKAGES"] for m in collect_submodules(p)}
    missing = source_modules() - hidden
    assert not missing, f"modules the bundle would not carry: {sorted(missing)}"
    # the tables that name modules by string point into those packages
    from rigcal.app.cli.commands import COMMANDS
    from rigcal.app.methods.registry import METHODS
    from rigcal.drivers.specs import CAMERA_KINDS, STAGE_KINDS

    named = {m for m, _ in COMMANDS.values()} | {s.solver.partition(":")[0] for s in METHODS.values()}
    named |= {v.partition(":")[0] for v in (*CAMERA_KINDS.values(), *STAGE_KINDS.values())}
    assert named <= hidden, f"named in a table but not collected: {sorted(named - hidden)}"
    assert {"rigcal.calib.models.pinhole", "rigcal.calib.models.kannala_brandt", "rigcal.calib.models.tsai",
            "rigcal.app.cli.gui", "rigcal.app.gui.main", "rigcal.app.gui_state.host"} <= hidden


def test_nothing_that_rigcal_imports_is_excluded():
    ns = spec_namespace()
    excluded = ns["EXCLUDES"]
    hits = sorted(m for m in imported_modules() for x in excluded if m == x or m.startswith(x + "."))
    assert not hits, f"rigcal imports modules the spec excludes: {hits}"
    assert {"QtCore", "QtGui", "QtWidgets"}.isdisjoint(ns["QT_UNUSED"])
    assert {"pytest", "hypothesis", "rerun_cli", "PySide6.QtQuick", "PySide6.QtNetwork"} <= set(excluded)


def test_the_platforms_of_a_bench_pc_stay_and_kiosk_platforms_go():
    dropped = spec_namespace()["_dropped"]
    plugins = site_folder("PySide6") / "Qt" / "plugins"
    for name in ("libqxcb.so", "libqwayland.so", "libqoffscreen.so", "libqminimal.so"):
        assert (plugins / "platforms" / name).is_file()
        assert not dropped(f"PySide6/Qt/plugins/platforms/{name}")
    for name in ("libqvnc.so", "libqlinuxfb.so", "libqeglfs.so"):
        assert dropped(f"PySide6/Qt/plugins/platforms/{name}")
    assert dropped("PySide6/Qt/plugins/platformthemes/libqgtk3.so")
    assert not dropped("PySide6/Qt/plugins/platformthemes/libqxdgdesktopportal.so")
    assert dropped("pyarrow/_flight.cpython-311-x86_64-linux-gnu.so") and dropped("libarrow_flight.so.2600")
    assert not dropped("pyarrow/lib.cpython-311-x86_64-linux-gnu.so")


def bundled_qt_plugin_folders(excluded: list[str]) -> set[str]:
    """The Qt plugin folders that PyInstaller's Qt hooks collect for the Qt modules the bundle keeps
    (its own table of which module brings which plugins)."""
    from PyInstaller.utils.hooks.qt._modules_info import QT_MODULES_INFO

    def for_pyside6(bindings: set[str]) -> bool:  # {"PySide2"}: only there; {"!PySide2"}: all but there
        return not bindings or "PySide6" in bindings or any(b.startswith("!") and b != "!PySide6" for b in bindings)

    modules = [m for m in QT_MODULES_INFO if m.module and for_pyside6(set(m.bindings or ()))]
    kept = {m.module for m in modules if f"PySide6.{m.module}" not in excluded}
    assert {"QtCore", "QtGui", "QtWidgets"} <= kept
    return {p for m in modules if m.module in kept for p in (m.plugins or [])}


def collected_plugin(plugin: Path, qt_lib: Path) -> bool:
    """PyInstaller's check of a Qt plugin: collected only if every Qt library it links is in the wheel."""
    return all((qt_lib / lib).exists() for lib in elf_needed(plugin) if lib.startswith("libQt6"))


def test_no_kept_library_links_against_a_dropped_one():
    # the failure this guards against: pyarrow's core links its substrait, dataset and parquet
    # libraries, and Qt plugins link QtNetwork, QtSvg and QtOpenGL, so none of those may go
    ns = spec_namespace()
    dropped, excluded = ns["_dropped"], ns["EXCLUDES"]
    site = site_folder("PySide6").parent
    qt = site / "PySide6" / "Qt"
    folders = bundled_qt_plugin_folders(excluded)
    sources = [f for f in (site / "PySide6").glob("Qt*.abi3.so") if f"PySide6.{f.name.split('.')[0]}" not in excluded]
    sources += [f for f in (qt / "plugins").rglob("*.so")
                if f.relative_to(qt / "plugins").parts[0] in folders and collected_plugin(f, qt / "lib")]
    sources += [*(site / "pyarrow").glob("*.cpython-*.so"), *(site / "cv2").glob("*.so"),
                *(site / "rerun_bindings").glob("*.so")]
    # the libraries of the wheels that the sources load, followed through their own links
    libraries = {f.name: f for d in (qt / "lib", site / "pyarrow") for f in d.glob("*.so*")}
    queue = [f for f in sources if not dropped(f.relative_to(site).as_posix())]
    seen: set[Path] = set()
    problems = []
    while queue:
        f = queue.pop()
        if f in seen:
            continue
        seen.add(f)
        for lib in elf_needed(f):
            if dropped(lib):
                problems.append(f"{f.relative_to(site).as_posix()} needs {lib}")
            elif lib in libraries:
                queue.append(libraries[lib])
    assert len(seen) > 50, f"only {len(seen)} libraries followed under {site}"
    assert "libqxcb.so" in {f.name for f in seen} and "libQt6Widgets.so.6" in {f.name for f in seen}
    assert not problems, "\n".join(problems)


def test_elf_reader_agrees_with_the_links_of_a_known_library():
    # pyarrow's Python extension links libarrow and libarrow_python (what ldd -d shows for it)
    lib = next((site_folder("pyarrow")).glob("lib.cpython-*.so"))
    needed = elf_needed(lib)
    assert any(n.startswith("libarrow.so.") for n in needed)
    assert any(n.startswith("libarrow_python.so.") for n in needed)
    assert "libc.so.6" in needed
