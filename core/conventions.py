"""The CONTRACT's defaults that more than one layer needs, stated once.

``DEFAULT_EPOCH`` is the mid-exposure instant of the paper's field-test night
(UTC); ``DEFAULT_GUIDE_MAG_RANGE`` the V range of the paper's guide catalog
(-0.62 ... 6.38), which decides which stars get tracking windows and count in
the extraction rate.
"""

from __future__ import annotations

__all__ = ["DEFAULT_EPOCH", "DEFAULT_GUIDE_MAG_RANGE"]

#: Mid-exposure instant of the paper's field test night (UTC).
DEFAULT_EPOCH = "2021-07-31T16:00:00"
#: V range of guide stars (the paper's guide catalog).
DEFAULT_GUIDE_MAG_RANGE = (-0.62, 6.38)
