"""Entry point of the crash test: ``rigcal capture`` on the fast fake devices (``fake:`` specs).

Usage: python -m rigcal.testing.run_capture --plan PLAN --out DIR   or   python run_capture.py --resume DIR
(any ``rigcal capture`` arguments). The recording is left out: this test is about the session.
"""

from __future__ import annotations

import argparse
import sys

from rigcal.app.cli import capture
from rigcal.app.services import capture as capture_service
from rigcal.drivers import specs

specs.CAMERA_KINDS["fake"] = "rigcal.testing.capture_fakes:open_noise_camera"
specs.STAGE_KINDS["fake"] = "rigcal.testing.capture_fakes:open_fast_stage"
capture_service.open_recorder = lambda session: None

parser = argparse.ArgumentParser()
parser.add_argument("--json", action="store_true")
capture.add_arguments(parser)
sys.exit(capture.run(parser.parse_args()))
