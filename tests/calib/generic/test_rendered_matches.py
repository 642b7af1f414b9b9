"""Generic calibration from rendered images (the ``generic-*-images`` demos' path): each grid a
ChArUco board rendered through the simulated camera, detected, matched densely by local
homographies (seed 002 §4), calibrated centrally (§2).

Bound. The renderer (blur 0.6 px, read noise 2 grey levels) gives corners some 0.03-0.07 px off
(the detector's noise, below the 0.1 px the exact-map tests inject); a pinhole's cells are exact
homographies, so dense matching adds no error of its own. So the rendered path must reach at least
what the exact maps with 0.1 px of noise reach on the same scene: ray angles (0.0089° RMS against
0.0128°) and Table 3's RMS (0.0142 % against 0.0146 %); and more than a noise-free calibration
(1e-6 %), since the detector has noise.
"""

from __future__ import annotations

from rigcal.app.demos.generic import ray_errors, rendered_matches, simulate
from rigcal.calib.generic.calibrate import calibrate_central


def test_pinhole_from_rendered_images_is_at_most_as_noisy_as_a_tenth_of_a_pixel():
    cam, scene, exact = simulate("pinhole", 3, noise_px=0.1)
    reference = calibrate_central(exact)
    m, left_out = rendered_matches(cam, scene, exact.lattice, 3)
    assert left_out == {} and len(m.grids) == 3
    cal = calibrate_central(m)
    assert cal.unposed == [] and cal.n_rays > 300
    assert 1e-4 < cal.rms_percent <= reference.rms_percent
    assert ray_errors(cam, cal)["ray_angle_rms_deg"] <= ray_errors(cam, reference)["ray_angle_rms_deg"]
