"""The search tree stage: point location over the critical regions, and its file.

- `empc_gen.tree.model`: `SearchTree`, `Table`, `BlockMap`, `Cell`; the Python walk and
  evaluation, line for line the C's.
- `empc_gen.tree.growth`: `build_tree`, from a `Solution` to a `SearchTree`.
- `empc_gen.tree.score`, `.points`, `.lp`: the split rule, and the two node splitters
  (point sets; LPs) that apply it.
- `empc_gen.tree.empc_file`: the ``.empc`` file (`dumps`, `loads`, `save`, `load`,
  `describe`).
"""

from empc_gen.tree.empc_file import FORMAT_VERSION, MAGIC, describe, dumps, load, loads, save
from empc_gen.tree.growth import MAX_DEPTH, build_tree
from empc_gen.tree.model import BlockMap, Cell, SearchTree, Step, Table
from empc_gen.tree.points import extreme_points

__all__ = [
    "FORMAT_VERSION", "MAGIC", "MAX_DEPTH", "BlockMap", "Cell", "SearchTree", "Step", "Table",
    "build_tree", "describe", "dumps", "extreme_points", "load", "loads", "save",
]
