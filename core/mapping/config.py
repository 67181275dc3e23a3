"""The mapping defaults, in one light module (no numpy, no numba; thesis §3.1.1).

`OccupancyMapper` (`mapqual.core.mapping.mapper`), the OctoMap library mapper behind the
same interface and the Python API's ``mapqual.build_map`` take their keyword defaults from
here, and build-map's options from ``build_map``'s signature (`mapqual_cli.options.api_option`),
so one change here changes the mapper, the API and the command's ``--help`` together.
Importing this module costs nothing: the CLI reads the defaults without loading the mapper.
"""

from __future__ import annotations

RES = 0.1  # voxel edge (m)
MAX_RANGE = 20.0  # rays are cut at this range (m); None: no cut
# OctoMap's sensor model and clamping (OccupancyOcTreeBase's defaults)
PROB_HIT = 0.7
PROB_MISS = 0.4
CLAMP_MIN = 0.1192
CLAMP_MAX = 0.971
