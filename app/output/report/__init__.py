"""``report.html``, the page a technician files with a calibrated rig: its content as plain data
(``data.py``), its figures (``figures.py``) and the page (``html.py``).

Sections: rig and devices, target, coverage of every camera's image, residuals per view and per
camera, parameters ± σ, the stage validation with pass/fail (seed 002 §5 and its Table 4 beside
ours), projection uncertainty and the cross-validation difference as heatmaps, software version
and date. What the report shows is gathered by ``app/services/report.py``; the figures go to a
rerun recording through ``app/output/recording.py``.
"""

from .data import TABLE4, ReportInputs
from .figures import Figure, heatmap, png_data_uri
from .html import render_html, write_html

__all__ = ["TABLE4", "Figure", "ReportInputs", "heatmap", "png_data_uri", "render_html", "write_html"]
