"""Independent reference: a static ideal spot against GalSim's Gaussian on the same grid."""

import dataclasses

import galsim
import numpy as np
import pytest

from starsmear.sim.render import render
from starsmear.sim.scene import Scene
from starsmear.sim.sensor import Sensor

DARK = dataclasses.replace(Sensor(), background_e_per_px_per_s=0.0, dark_current_e_per_s=0.0)
GSP = galsim.GSParams(kvalue_accuracy=1e-12, xvalue_accuracy=1e-12, folding_threshold=1e-8,
                      maxk_threshold=1e-8, realspace_relerr=1e-10, integration_relerr=1e-10,
                      integration_abserr=1e-14)


@pytest.mark.parametrize("method,integrated", [("auto", True), ("no_pixel", False)])
@pytest.mark.parametrize("x,y", [(511.0, 511.0), (511.3, 510.77)])
def test_static_spot_equals_galsim(method, integrated, x, y):
    flux = 1e4
    sc = Scene.from_pixels([x], [y], sensor=DARK, exposure_s=1.0, flux_e_per_s=[flux])
    img = render(sc, DARK, ideal=True, integrated=integrated).pixels.astype(float)
    n = 21
    x0, y0 = int(round(x)) - n // 2, int(round(y)) - n // 2
    ours = img[y0:y0 + n, x0:x0 + n]
    # GalSim: 1-based image bounds; our pixel centre i is GalSim's true_center convention i+1
    g = galsim.Gaussian(sigma=DARK.psf_sigma_px, flux=flux, gsparams=GSP)
    im = galsim.ImageD(galsim.BoundsI(x0 + 1, x0 + n, y0 + 1, y0 + n), scale=1.0)
    g.drawImage(im, method=method, offset=galsim.PositionD(x + 1, y + 1) - im.true_center)
    ref = im.array
    assert np.max(np.abs(ours - ref)) < 1e-6 * ref.max()
