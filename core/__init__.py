"""mapqual.core: the science — grids, mapping, cuboids, metrics, statistics, predictors, NBV, simulator.

It works on numpy arrays and small types and imports neither `mapqual.formats` nor the CLI
(tests/test_layers.py); one subpackage per stage: base, mapping, reference, quality,
degradation, stats, nbv, sim, and the study runner.
"""

from mapqual.core._version import __version__

__all__ = ["__version__"]
