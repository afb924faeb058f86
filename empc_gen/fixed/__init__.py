"""Fixed-point builds (``[codegen] real = "fixed"``): formats, quantised tables, error bound.

`plan` (`empc_gen.fixed.plan`) chooses every format from the domain, proves by interval
analysis that no sum overflows, quantises the tables and derives the error against the
float64 law; its module docstring is the derivation. `formats` holds the format rules,
`wrong_leaf` the error of a plane test that errs, `attitude` the CORDIC attitude and
`observer` the integer estimator.
"""

from empc_gen.fixed.formats import API_Q, INT32_MAX
from empc_gen.fixed.plan import FixedPlan, FixedTables, plan

__all__ = ["API_Q", "INT32_MAX", "FixedPlan", "FixedTables", "plan"]
