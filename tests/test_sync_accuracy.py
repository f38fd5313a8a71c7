"""Accuracy against the truth: devsim with noise off sweeps office.json through the real laser and
PTU drivers and sync on the isolated bus.  Every point within 4.5 m must lie on a true surface:
per-beam timing (algorithm 3) RMS <= 3 mm and max <= 10 mm, while one tilt per revolution
(algorithm 2, the thesis') shows its error of tens of mm on the same scans."""
from __future__ import annotations

import numpy as np
import pytest

from test_sync_common import alg2_displacement, chain_available, run_chain_sweep, truth_errors
from tiltmap import paths
from tiltmap_lcm import sweep_status_t

REASON = chain_available()
pytestmark = pytest.mark.skipif(REASON is not None, reason=REASON or "")


def test_office_sweep_on_the_true_surfaces(bus):
    from tiltmap.scene import Scene
    scene_path = paths.SCENES / "office.json"
    clouds, final = run_chain_sweep(bus, scene_path, algorithms=(3, 2))
    assert final.state == sweep_status_t.DONE, final.message
    assert 115 <= len(clouds[3]) <= 130, len(clouds[3])   # 121 revolutions for -45..15 by 0.5
    assert len(clouds[2]) == len(clouds[3])
    scene = Scene.load(scene_path)
    d3, d2 = truth_errors(scene, clouds[3]), truth_errors(scene, clouds[2])
    assert len(d3) > 40000
    rms3, max3 = float(np.sqrt(np.mean(d3 ** 2))), float(d3.max())
    print(f"algorithm 3: rms {rms3 * 1e3:.2f} mm, max {max3 * 1e3:.2f} mm over {len(d3)} points; "
          f"algorithm 2: rms {np.sqrt(np.mean(d2 ** 2)) * 1e3:.2f} mm, max {d2.max() * 1e3:.2f} mm")
    assert rms3 <= 0.003 and max3 <= 0.010, (rms3, max3)
    # Algorithm 2 on the same readings: how far each point is from where algorithm 3 (on the true
    # surfaces to half a millimetre) puts it.  A reading straight ahead comes 37.5 ms after step 0,
    # when the tilt has moved 0.19 deg: 15 mm at 4.5 m (sideways readings, later in the scan, lie
    # closer to the tilt axis and move less).
    disp = alg2_displacement(clouds[2], clouds[3])
    print(f"algorithm 2 displacement: max {disp.max() * 1e3:.1f} mm, rms {np.sqrt(np.mean(disp ** 2)) * 1e3:.1f} mm")
    assert disp.max() >= 0.012, disp.max()
    assert d2.max() >= 0.010 and np.sqrt(np.mean(d2 ** 2)) > 3 * rms3
