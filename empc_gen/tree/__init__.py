"""The search tree stage: point location over the critical regions, and its file.

- `empc_gen.tree.model`: `SearchTree`, `Table`, `BlockMap`, `Cell`; the Python walk and
  evaluation, line for line the C's.
- `empc_gen.tree.growth`: `build_tree`, from a `Solution` to a `SearchTree`.
- `empc_gen.tree.score`, `.points`, `.lp`: the split rule, and the two node splitters
  (point sets; LPs) that apply it.
- `empc_gen.tree.empc_file`: the ``.empc`` file (`dumps`, `loads`, `save`, `load`,
  `describe`).

The names below are imported from their modules on first use, so that importing one
module of the stage (the model, on the vehicle side) does not import the others.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from empc_gen.tree.empc_file import (
        FORMAT_VERSION,
        MAGIC,
        describe,
        dumps,
        load,
        loads,
        save,
    )
    from empc_gen.tree.growth import MAX_DEPTH, build_tree
    from empc_gen.tree.model import BlockMap, Cell, SearchTree, Step, Table
    from empc_gen.tree.points import extreme_points

_WHERE = {
    **dict.fromkeys(("FORMAT_VERSION", "MAGIC", "describe", "dumps", "load", "loads", "save"),
                    "empc_file"),
    **dict.fromkeys(("MAX_DEPTH", "build_tree"), "growth"),
    **dict.fromkeys(("BlockMap", "Cell", "SearchTree", "Step", "Table"), "model"),
    "extreme_points": "points",
}


def __getattr__(name: str) -> Any:
    """Import a public name of the stage from its module on first use."""
    if name in _WHERE:
        return getattr(importlib.import_module(f"empc_gen.tree.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'empc_gen.tree' has no attribute {name!r}")


__all__ = [
    "FORMAT_VERSION", "MAGIC", "MAX_DEPTH", "BlockMap", "Cell", "SearchTree", "Step", "Table",
    "build_tree", "describe", "dumps", "extreme_points", "load", "loads", "save",
]
