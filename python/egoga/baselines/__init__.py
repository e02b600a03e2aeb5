"""Baselines for the comparison table (issue 4, the paper's Table 3): classical estimators run on the
same frames as egoga, each a short implementation on OpenCV.

* ``orb_vo``: monocular ORB features, essential matrix, scale from the camera height (VISO2-M idea);
* ``ecc_bev``: OpenCV's ECC alignment (Euclidean) of egoga's BEVs;
* ``phase_bev``: phase correlation on egoga's BEVs (rotation from polar spectra, then translation).

::

    est = BASELINES["ecc_bev"](dataset, config)   # config: egoga.config.load_config(...)
    res = est.run()                                # BaselineResult: motions, poses, seconds, flags
"""

from __future__ import annotations

from egoga.baselines._common import Baseline, BaselineResult
from egoga.baselines.ecc_bev import EccBev
from egoga.baselines.orb_vo import OrbVo
from egoga.baselines.phase_bev import PhaseBev

#: name -> class taking (dataset, config)
BASELINES: dict[str, type[Baseline]] = {
    OrbVo.name: OrbVo,
    EccBev.name: EccBev,
    PhaseBev.name: PhaseBev,
}

__all__ = ["BASELINES", "Baseline", "BaselineResult", "EccBev", "OrbVo", "PhaseBev"]
