"""What rigcal hands people and other programs besides calibration files: the rerun recording (the
only importer of rerun), the HTML report, progress on stderr."""
