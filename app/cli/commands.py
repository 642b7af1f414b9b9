"""One module per ``rigcal`` subcommand: ``add_arguments(parser)`` and ``run(args) -> int``.

Modules import only argparse-level things at the top, so that ``--help`` stays instant;
heavy imports happen inside ``run``.
"""

#: subcommand -> (module, one-line help), in the order ``rigcal --help`` lists them
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("rigcal.app.cli.demo", "capture, calibrate and validate a simulated session"),
    "calibrate": ("rigcal.app.cli.calibrate", "calibrate from a session or image folders"),
    "capture": ("rigcal.app.cli.capture", "run a capture plan into a session, or resume one"),
    "devices": ("rigcal.app.cli.devices", "list cameras (V4L2) and serial ports"),
    "target": ("rigcal.app.cli.target", "write a printable calibration board (PDF, SVG, PNG) and its target YAML"),
    "validate": ("rigcal.app.cli.validate",
                 "validate a calibration against the stage motion (turntable circles, linear-stage straightness)"),
    "report": ("rigcal.app.cli.report", "write a self-contained report.html of a session's calibration"),
    "gui": ("rigcal.app.cli.gui", "open the desktop application"),
    "export": ("rigcal.app.cli.export", "write a calibration in other systems' formats, or convert between them"),
    "rectify": ("rigcal.app.cli.rectify", "rectify a stereo session's image pairs and compute their disparity maps"),
    "orient": ("rigcal.app.cli.orient", "report a calibrated rig in a world frame given by points or a marked view"),
}
