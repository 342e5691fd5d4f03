"""Beam templates: the receive pattern B of one surface antenna around its look direction.

One file format (:mod:`wi2sar.template.format`), model and measured sources, and the differentiable
lookup s_i(u) = B(R_u^-1 L_i) used by the estimator and the layout optimizer.
"""

from wi2sar.template.format import Template, load_template, save_template

__all__ = ["Template", "load_template", "save_template"]
