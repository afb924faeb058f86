"""The generated C's contract: status codes, C types, table store sizes, libm names.

Every stage that speaks to the C, or about it, reads these from here: the tree's Python
evaluation and the step's twin return the same status codes, emit writes them into the
header and report.json, the layout sizes the tables with the same store sizes, and the
simulation compares the C's statuses with Python's. Nothing here imports another module
of empc_gen.
"""

from __future__ import annotations

# <NAME>_OK, <NAME>_ERR_...: the return values of every API function.
STATUS_CODES: dict[str, int] = {"OK": 0, "ERR_NONFINITE": -1, "ERR_DOMAIN": -2,
                                "ERR_UNAVAILABLE": -3, "ERR_ARGUMENT": -4}
STATUS_OK = STATUS_CODES["OK"]
STATUS_NONFINITE = STATUS_CODES["ERR_NONFINITE"]      # a NaN or infinite input
STATUS_DOMAIN = STATUS_CODES["ERR_DOMAIN"]            # theta outside the solved domain
STATUS_UNAVAILABLE = STATUS_CODES["ERR_UNAVAILABLE"]  # <name>_solve in a first-move build
STATUS_ARGUMENT = STATUS_CODES["ERR_ARGUMENT"]        # <name>_reference_window's segments

# The C type of <name>_real_t and <name>_store_t, and a stored table entry's bytes.
C_TYPES: dict[str, str] = {"float32": "float", "float64": "double", "fixed": "int32_t"}
STORE_BYTES: dict[str, int] = {"float32": 4, "float64": 8, "fixed": 4}
# The unit roundoff of the floating-point real types (half an ulp of 1).
UNIT_ROUNDOFF: dict[str, float] = {"float32": 2.0**-24, "float64": 2.0**-53}

# The libm functions of eq. 5 per floating-point real type (the fixed build calls none).
LIBM: dict[str, dict[str, str]] = {
    "float32": {"sqrt": "sqrtf", "sin": "sinf", "cos": "cosf", "asin": "asinf", "atan": "atanf"},
    "float64": {"sqrt": "sqrt", "sin": "sin", "cos": "cos", "asin": "asin", "atan": "atan"},
}

# The fixed-point attitude's CORDIC iterations: the length of its arctangent table.
CORDIC_ITERATIONS = 24
