# PyInstaller spec: a one-folder bundle of rigcal (command line and GUI) for Linux x86-64.
#
#   .venv/bin/pyinstaller --noconfirm --distpath dist --workpath build/pyinstaller packaging/rigcal.spec
#
# gives dist/rigcal/rigcal (the executable) beside dist/rigcal/_internal (Python, the libraries,
# Qt). packaging/build.sh runs this; packaging/smoke_test.sh runs the result away from the source.
#
# Why each list below holds what it holds:
# - HIDDEN: the command line imports its subcommand modules by name (app/cli/commands.py COMMANDS), the
#   method and scenario tables name "module:function" strings, camera models register themselves
#   when their module is imported, device specs map to factories by module name, and the GUI's
#   device host unpickles state objects by module name. None of that is visible to the import
#   analysis, so every module of the three rigcal packages goes in.
# - EXCLUDES: test and development tools, and the Qt modules that rigcal does not use (only
#   QtCore, QtGui and QtWidgets are imported, by app/gui); each Qt module left out also drops its
#   shared libraries and plugins.
# - DROP_BINARIES, DROP_PLACES, DROP_MODULES: pyarrow (needed by rerun) ships libraries for
#   services a bench PC never talks to, Qt ships plugins for kiosks; the smoke test runs the demo
#   (which writes a rerun recording) and checks with ldd that every library left in the bundle
#   finds what it links against.
# - The rerun viewer (package rerun_cli, a 280 MB executable) is not bundled: rigcal writes
#   recordings without it, and a viewer installed on its own opens them.

import shutil
import sys
from pathlib import Path

from PyInstaller.utils.hooks import collect_data_files, collect_submodules, copy_metadata

REPO = Path(SPECPATH).resolve().parent  # noqa: F821 - SPECPATH is defined by PyInstaller
ENTRY = REPO / "packaging" / "rigcal_main.py"
ICON = REPO / "packaging" / "icons" / "rigcal.png"

if not sys.platform.startswith("linux"):
    raise SystemExit("packaging/rigcal.spec builds the Linux x86-64 bundle; run it on Linux")

PACKAGES = ("rigcal.app", "rigcal.calib", "rigcal.drivers")

# The import analysis finds modules on the file system by their import names, and the repository
# keeps rigcal.app in app/ (a setuptools package-dir mapping that only an installed finder knows):
# so the three folders are copied under their import names, a fresh copy for every build.
STAGE = Path(globals().get("workpath", REPO / "build" / "pyinstaller")) / "src"  # workpath: --workpath
shutil.rmtree(STAGE, ignore_errors=True)
for package in PACKAGES:
    shutil.copytree(REPO / package.split(".")[1], STAGE / "rigcal" / package.split(".")[1],
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))

HIDDEN = sorted({m for p in PACKAGES for m in collect_submodules(p)})

DATAS = [d for p in PACKAGES for d in collect_data_files(p)]
# rigcal --version reads the version from the installed distribution's metadata
DATAS += copy_metadata("rigcal")
DATAS += [(str(ICON), "share/icons")]

QT_UNUSED = (
    "Qt3DAnimation", "Qt3DCore", "Qt3DExtras", "Qt3DInput", "Qt3DLogic", "Qt3DRender",
    "QtBluetooth", "QtCharts", "QtConcurrent", "QtDataVisualization", "QtDesigner", "QtGraphs",
    "QtGraphsWidgets", "QtHelp", "QtHttpServer", "QtLabsStyleKit", "QtLocation", "QtMultimedia",
    "QtMultimediaWidgets", "QtNetwork", "QtNetworkAuth", "QtNfc", "QtOpenGL", "QtOpenGLWidgets",
    "QtPdf", "QtPdfWidgets", "QtPositioning", "QtPrintSupport", "QtQml", "QtQmlFeatures", "QtQuick",
    "QtQuick3D", "QtQuickControls2", "QtQuickTest", "QtQuickWidgets", "QtRemoteObjects", "QtScxml",
    "QtSensors", "QtSerialBus", "QtSerialPort", "QtSpatialAudio", "QtSql", "QtStateMachine", "QtSvg",
    "QtSvgWidgets", "QtTest", "QtTextToSpeech", "QtUiTools", "QtWebChannel", "QtWebEngineCore",
    "QtWebEngineQuick", "QtWebEngineWidgets", "QtWebSockets", "QtWebView", "QtXml",
)

EXCLUDES = [
    "tkinter", "_tkinter", "pytest", "_pytest", "pytestqt", "hypothesis", "IPython", "matplotlib",
    "pandas", "polars", "PyInstaller", "pip", "setuptools", "importlinter", "grimp", "ruff",
    "rerun_cli", "pyarrow.tests", "numpy.tests", "scipy.tests",
    *(f"PySide6.{m}" for m in QT_UNUSED),
]

# shared libraries left out by file-name prefix (see the note at the top)
DROP_BINARIES = (
    "libarrow_flight", "libarrow_python_flight", "libarrow_s3", "libQt6Quick", "libQt6Qml",
    "libQt6Designer", "libQt6Pdf", "libQt6EglFs", "libQt6EglFS",
)
# files left out by their place in the bundle:
# - the GTK 3 platform theme would carry the build machine's GTK, cairo and glib (40 libraries)
#   into the bundle, where they would meet the bench PC's own GTK modules; Qt's own Fusion style
#   and the XDG desktop portal theme remain;
# - framebuffer, VNC and EGL-device platforms are for kiosks, not for a bench PC's desktop
#   (xcb, wayland, offscreen and minimal remain);
# - the translations of Qt's own dialogs (rigcal speaks English), pyarrow's C++ headers.
DROP_PLACES = (
    "PySide6/Qt/plugins/platformthemes/libqgtk3",
    "PySide6/Qt/plugins/platforms/libqeglfs", "PySide6/Qt/plugins/platforms/libqlinuxfb",
    "PySide6/Qt/plugins/platforms/libqvnc", "PySide6/Qt/plugins/platforms/libqvkkhrdisplay",
    "PySide6/Qt/plugins/platforms/libqminimalegl", "PySide6/Qt/plugins/egldeviceintegrations/",
    "PySide6/Qt/translations/", "pyarrow/include/",
)
# pyarrow modules for Arrow Flight RPC and for cloud and Hadoop file systems (which load the
# libraries above); pyarrow.fs imports the file-system ones only if present. pyarrow's core links
# against its dataset, parquet, acero and substrait libraries, so those stay.
DROP_MODULES = (
    "pyarrow._flight", "pyarrow.flight", "pyarrow._s3fs", "pyarrow._azurefs", "pyarrow._gcsfs",
    "pyarrow._hdfs", "pyarrow._orc", "pyarrow._dataset_orc", "pyarrow.orc", "pyarrow._pyarrow_cpp_tests",
)
EXCLUDES += list(DROP_MODULES)


def _dropped(dest: str) -> bool:
    """Whether the file that would land at ``dest`` (relative to _internal) is left out."""
    if Path(dest).name.startswith(DROP_BINARIES) or dest.startswith(DROP_PLACES):
        return True
    # extension modules arrive as "pyarrow/_flight.cpython-311-....so"
    dotted = dest.replace("/", ".")
    return any(dotted.startswith(m + ".") for m in DROP_MODULES)


def _prune(binaries: list) -> list:
    """``binaries`` without the dropped files and without the top-level system libraries that only
    dropped files needed. ldd gives a file's whole dependency closure, so a candidate (a library in
    the closure of a dropped file) stays exactly when it is in the closure of a kept file that is
    not a candidate itself."""
    from PyInstaller.depend.bindepend import get_imports

    def closure(entries: list) -> set[str]:
        return {Path(name).name for _, src, _ in entries for name, _ in get_imports(src)}

    kept = [b for b in binaries if not _dropped(b[0])]
    candidates = closure([b for b in binaries if _dropped(b[0])])
    needed = closure([b for b in kept if b[0] not in candidates])
    return [b for b in kept if b[0] not in candidates or b[0] in needed]


a = Analysis(  # noqa: F821 - Analysis, PYZ, EXE, COLLECT are defined by PyInstaller
    [str(ENTRY)],
    pathex=[str(STAGE)],
    binaries=[],
    datas=DATAS,
    hiddenimports=HIDDEN,
    hookspath=[],
    hooksconfig={},
    runtime_hooks=[],
    excludes=EXCLUDES,
    noarchive=False,
    optimize=0,
)
a.binaries = _prune(a.binaries)
a.datas = [d for d in a.datas if not _dropped(d[0])]

pyz = PYZ(a.pure)  # noqa: F821

# strip=False: stripping every library breaks those that auditwheel relocated with patchelf
# (numpy's OpenBLAS then fails with "ELF load command address/offset not page-aligned");
# build.sh strips rerun's native module alone, which is not one of them
exe = EXE(  # noqa: F821
    pyz,
    a.scripts,
    [],
    exclude_binaries=True,
    name="rigcal",
    debug=False,
    bootloader_ignore_signals=False,
    strip=False,
    upx=False,
    console=True,
)

coll = COLLECT(  # noqa: F821
    exe,
    a.binaries,
    a.datas,
    strip=False,
    upx=False,
    name="rigcal",
)
