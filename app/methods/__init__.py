"""The methods of ``rigcal calibrate --method NAME``: the registry and one adapter module per family
(board bundle and point methods, stereo and hand-eye, generic, self-calibration)."""
