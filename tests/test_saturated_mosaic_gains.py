"""A colour mosaic's site gains over a recording whose lamps clip in some frames (issue 25):
measured on the unclipped frames, where there are any (diagnose.site_gains.site_gains_of).

Frames drawn here as in tests/test_mosaic_diagnose.py (two sharp disks on an RGGB sensor, site
gains R 1, G 0.1, B 0.03, Poisson electrons and read noise, a real EXR with the mosaic
declared); the white level at 1.0 (4800 e-), the lamps at 0.6 of it (unclipped) or at 2 x it
(R clipped: against it a frame reads G ~0.19, B ~0.06). Expected: the drawn gains, within the
estimator's own bias on small lamps (the neighbour mean under-reads the peak: G +4 %, B +8 %,
frames.response.estimate_site_gains).
"""

import numpy as np

from test_mosaic_diagnose import E_PER_RADIANCE, GAINS, covered, draws, site_gains

SHAPE = (40, 130)
CENTRES = ((18.3, 20.4), (108.3, 20.3))  # (u, v) px: 90 px apart
RADIUS = 4.5


def _frames(tmp_path, level, n, seed):
    light = covered(CENTRES, RADIUS, 0.0, SHAPE) * level * E_PER_RADIANCE
    return list(draws(tmp_path, n, light * site_gains(*SHAPE), seed=seed, white_level=1.0))


def test_site_gains_come_from_the_unclipped_frames(tmp_path):
    from diagnose.site_gains import site_gains_of

    (tmp_path / "lit").mkdir()
    (tmp_path / "clipped").mkdir()
    lit = _frames(tmp_path / "lit", 0.6, 2, seed=1)
    clipped = _frames(tmp_path / "clipped", 2.0, 3, seed=2)  # (the median's majority)
    pixels = {"cfa_pattern": "RGGB", "lamp_colour": "R"}
    both = np.array(site_gains_of(lit + clipped, pixels))
    assert np.all(np.abs(both / GAINS - 1) < 0.15), both
    # Clipped frames alone: right against each other, not against the clipped R.
    alone = np.array(site_gains_of(clipped, pixels))
    assert alone[1] > 1.5 * GAINS[1], alone
    assert abs(alone[1] / alone[2] / (GAINS[1] / GAINS[2]) - 1) < 0.15, alone
