"""Lens specifications: TOML files -> validated frozen dataclasses (the first stage)."""

from wi2sar.spec.lens import LensSpec, load_lens, parse_lens
from wi2sar.spec.mixing import MIXING_RULES, effective_eps, fraction_for_eps

__all__ = ["LensSpec", "load_lens", "parse_lens", "MIXING_RULES", "effective_eps", "fraction_for_eps"]
