"""Direction finding from per-antenna RSS: the jitted template-correlation estimator, its search grids,
the public :class:`DirectionFinder`, and the authors-compatible baseline (:mod:`wi2sar.doa.authors`)."""

from wi2sar.doa.finder import DirectionFinder

__all__ = ["DirectionFinder"]
