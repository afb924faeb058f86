"""``python -m empc_gen.mcu DIR``: sizes, symbols and instruction counts as JSON."""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from empc_gen import mcu
from empc_gen.bezier import FloatArray
from empc_gen.errors import EmpcError
from empc_gen.mcu.emulator import Emulator, StepInput, summary
from empc_gen.mcu.walks import deepest_thetas
from empc_gen.report import read_report
from empc_gen.toolchain import (
    TARGETS,
    Target,
    compile_objects,
    get_target,
    section_sizes,
    soft_float_helpers,
    undefined_symbols,
)
from empc_gen.tree.empc_file import load as load_tree


def _figures(directory: Path, target: Target, thetas: FloatArray, yaws: FloatArray,
             deepest: FloatArray, gain: float | None) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix=f"empc_{target.name}_") as tmp:
        objects = compile_objects(directory, target, Path(tmp) / "objects")
        symbols = undefined_symbols(objects, target)
        out: dict[str, Any] = {"sizes": section_sizes(objects, target),
                               "undefined": sorted(symbols),
                               "float_helpers": sorted(soft_float_helpers(symbols))}
        if target.cpu is None:
            return out
        emulator = Emulator(directory, target, workdir=Path(tmp) / "elf")
        assert emulator.elf is not None
        out["elf_sizes"] = section_sizes([emulator.elf], target)["total"]
    counts: dict[str, Any] = {"solve": {}, "step": {}}
    sweep = np.linspace(-math.pi, math.pi, 17)  # the deepest walks at every 22.5 deg of yaw
    for label, points, steps in (
            ("realistic", thetas, list(zip(thetas, yaws, strict=False))),
            ("deepest", deepest, list(itertools.product(deepest, sweep)))):
        if not len(points):
            continue
        counts["solve"][label] = summary([emulator.solve(th) for th in points])
        if gain is not None:
            counts["step"][label] = summary(
                [emulator.run(StepInput.from_theta(th, gain, yaw,
                                                   n_disturbance=emulator.n_disturbance,
                                                   lead_s=emulator.lead_s,
                                                   n_axes=emulator.n_axes,
                                                   n_limits=emulator.n_limits))
                 for th, yaw in steps])
    out["instructions"] = counts
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Print sizes, symbols and instruction counts of a build directory as JSON."""
    parser = argparse.ArgumentParser(prog="python -m empc_gen.mcu", description=mcu.__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("directory", type=Path, help="a directory written by empc-gen build")
    parser.add_argument("--target", action="append", choices=sorted(TARGETS),
                        help="repeatable; default cortex-m4f and cortex-m0plus")
    parser.add_argument("--spec", type=Path,
                        help="the build's spec: realistic thetas (verify.realistic_thetas)")
    parser.add_argument("-n", type=int, default=200, help="realistic thetas (with --spec)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    try:
        report = read_report(args.directory)
        thetas, gain = np.zeros((0, 0)), report.velocity_gain_s  # T / n
        rng = np.random.default_rng(args.seed)
        if args.spec is not None:
            from empc_gen.formulate import formulate
            from empc_gen.spec import load_spec
            from empc_gen.verify import realistic_thetas
            spec = load_spec(args.spec)
            thetas = realistic_thetas(spec, formulate(spec), args.n, rng)
            gain = spec.mpc.horizon_s / spec.mpc.degree
        tree = load_tree(args.directory / f"{report.name}.empc")
        deepest = deepest_thetas(tree, float32=report.real == "float32")
        yaws = rng.uniform(-math.pi, math.pi, size=max(len(thetas), len(deepest)))
        result = {name: _figures(args.directory, get_target(name), thetas, yaws, deepest, gain)
                  for name in (args.target or ["cortex-m4f", "cortex-m0plus"])}
    except EmpcError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
