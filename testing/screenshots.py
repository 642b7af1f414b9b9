"""The report's screenshots in ``docs/screenshots/``: ``rigcal demo`` (five poses), ``rigcal report``
on its session, and the page's first screen as headless Chromium shows it at 1280 × 860.

    python -m rigcal.testing.screenshots docs/screenshots

The reopened session's panels (``reopened_*.png``) are written by the desktop program's test with
``RIGCAL_SCREENSHOTS=docs/screenshots`` (``tests/app/gui/test_first_hour.py``).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

#: the browser window of the first screen (CSS pixels)
FIRST_SCREEN = (1280, 860)


def chromium() -> str:
    """The headless Chromium of this machine; RuntimeError naming how to install it."""
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path
    raise RuntimeError("headless Chromium is needed for the screenshots: apt-get install -y chromium")


def screenshot(page: Path, out: Path, size: tuple[int, int] = FIRST_SCREEN) -> Path:
    """``page`` (an HTML file) as headless Chromium draws it in a window of ``size``, saved as ``out``."""
    with tempfile.TemporaryDirectory(prefix="rigcal-chromium-") as profile:
        subprocess.run([chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                        "--disable-background-networking", "--disable-component-update", "--disable-sync",
                        f"--user-data-dir={profile}", "--hide-scrollbars", f"--window-size={size[0]},{size[1]}",
                        f"--screenshot={out}", page.resolve().as_uri()], capture_output=True, timeout=120, check=True)
    return out


def report_first_screen(folder: Path) -> Path:
    """Run the demo and its report in a temporary folder; write ``report_first_screen.png`` into ``folder``."""
    from rigcal.app.cli import main
    from rigcal.testing.demo_sessions import shared_demo

    folder = folder.resolve()
    session, _status, _summary = shared_demo()
    here = Path.cwd()
    os.chdir(session.parent)  # the page names the session as a person started it: demo-session/…
    try:
        if main(["report", session.name, "--no-recording"]) != 0:
            raise RuntimeError(f"rigcal report {session} failed")
    finally:
        os.chdir(here)
    folder.mkdir(parents=True, exist_ok=True)
    return screenshot(session / "results" / "report.html", folder / "report_first_screen.png")


def main() -> None:
    p = argparse.ArgumentParser(description="write the report's first-screen screenshot")
    p.add_argument("folder", type=Path, help="where the PNG goes (docs/screenshots)")
    print(report_first_screen(p.parse_args().folder))


if __name__ == "__main__":
    main()
