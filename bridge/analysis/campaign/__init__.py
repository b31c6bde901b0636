"""Monte Carlo robustness campaigns: many flights over what varies on real airframes.

A campaign samples a box of parameters (:mod:`.space`, :mod:`.sampling`), flies each sample
in-process on the nonlinear hybrid plant with a gain designed on the nominal airframe
(:mod:`.run`), on a local process pool or a Dask cluster (:mod:`.schedulers`), streams the
rows to a directory (:mod:`.store`), and sums them up with intervals, bins and figures
(:mod:`.report`). :mod:`.session` ties these together; ``quadpayload campaign`` is the CLI.
"""

from quadpayload.bridge.analysis.campaign.run import Criteria, Setup, fly
from quadpayload.bridge.analysis.campaign.session import (
    Campaign,
    Definition,
    compare,
    create,
    execute,
    finalize,
    replay,
)
from quadpayload.bridge.analysis.campaign.space import (
    PARAMETERS,
    PENDING,
    Box,
    CampaignError,
    build_box,
)

__all__ = [
    "PARAMETERS",
    "PENDING",
    "Box",
    "Campaign",
    "CampaignError",
    "Criteria",
    "Definition",
    "Setup",
    "build_box",
    "compare",
    "create",
    "execute",
    "finalize",
    "fly",
    "replay",
]
