"""mapqual.core: the science — grids, mapping, cuboids, metrics, statistics, predictors, NBV, simulator."""

from mapqual.core._version import __version__

__all__ = ["__version__"]
