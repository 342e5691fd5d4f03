"""Antenna arrays on the lens: layout files, the Fisher-information bound, layout co-optimization."""

from wi2sar.array.layout import Layout, load_layout

__all__ = ["Layout", "load_layout"]
