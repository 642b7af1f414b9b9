"""Benchmarks against OpenCV on identical inputs, in one process; ``make bench`` prints ratios."""

import os

# as the command line runs (rigcal.app.cli): one OpenBLAS thread unless the environment says
# otherwise; set before numpy is imported by any bench module
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
