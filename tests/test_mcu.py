"""Cortex-M cross-builds: strict compiles, sections, and emulated outputs against the host build."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import PAPER_TOML, REPO, case, paper_dict, solved
from empc_gen import mcu
from empc_gen.build import Command, Controller, load
from empc_gen.emit import render_files
from empc_gen.errors import BuildError
from empc_gen.formulate import formulate
from empc_gen.outdir import write_directory
from empc_gen.spec import Spec, parse_spec
from empc_gen.tree import build_tree
from empc_gen.tree import load as load_tree
from empc_gen.verify import realistic_thetas, uniform_thetas

unicorn = pytest.importorskip("unicorn")
pytestmark = pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None,
                                reason="arm-none-eabi-gcc is not installed")
ARM_TARGETS = ["cortex-m4f", "cortex-m0plus"]


@pytest.fixture(scope="module")
def paper(tmp_path_factory: pytest.TempPathFactory) -> tuple[Spec, Path, Controller]:
    spec = parse_spec(paper_dict(), source=str(PAPER_TOML))
    tree = build_tree(solved(spec), spec)
    out = write_directory(render_files(tree, spec), tmp_path_factory.mktemp("mcu") / "ctl")
    return spec, out, load(out)


@pytest.fixture(scope="module", params=[case(t, fast=t == "cortex-m4f") for t in ARM_TARGETS])
def emulator(request: pytest.FixtureRequest, paper, tmp_path_factory: pytest.TempPathFactory,
             ) -> mcu.Emulator:
    _, out, _ = paper
    return mcu.Emulator(out, request.param, workdir=tmp_path_factory.mktemp(request.param))


def deepest_of(out: Path, **options: int) -> np.ndarray:
    """`mcu.deepest_thetas` of a build directory's tree (its real type from the report)."""
    real = mcu.read_report(out).real
    return mcu.deepest_thetas(load_tree(out / "empc.empc"), float32=real == "float32",
                              **options)


def command_vector(command: Command) -> np.ndarray:
    return np.r_[command.accel, command.roll, command.pitch, command.thrust]


def test_both_targets_compile_with_werror(paper, tmp_path: Path) -> None:
    _, out, ctl = paper
    table_bytes = ctl.report.table_bytes_total
    for name in ARM_TARGETS:
        target = mcu.TARGETS[name]
        assert {"-Werror", "-Wall", "-Wextra", "-pedantic"} <= set(target.cflags)
        objects = mcu.compile_objects(out, target, tmp_path / name)
        assert [p.name for p in objects] == ["empc.o", "empc_data.o"]
        sizes = mcu.section_sizes(objects, target)
        assert sizes["empc.o"]["text"] > 0 and sizes["empc_data.o"]["text"] == 0
        # the one table object: the report's bytes plus at most the struct's padding
        assert table_bytes <= sizes["empc_data.o"]["rodata"] < table_bytes + 8
        assert sizes["total"]["text"] == sizes["empc.o"]["text"]


def test_m4f_objects_have_no_data_and_no_soft_float(paper, tmp_path: Path) -> None:
    _, out, _ = paper
    objects = mcu.compile_objects(out, "cortex-m4f", tmp_path)
    sizes = mcu.section_sizes(objects, "cortex-m4f")
    for obj in ("empc.o", "empc_data.o", "total"):
        assert sizes[obj]["data"] == 0 and sizes[obj]["bss"] == 0
    needed = mcu.undefined_symbols(objects, "cortex-m4f")
    assert "empc_tables" not in needed                       # defined by empc_data.o
    helpers = mcu.soft_float_helpers(needed)
    assert helpers == helpers & mcu.LIBM_NAMES               # FPU arithmetic, libm only
    assert {"sinf", "cosf", "asinf", "atanf"} <= helpers
    # float32 on the M0+ still goes through the run-time ABI's soft-float helpers
    m0 = mcu.undefined_symbols(mcu.compile_objects(out, "cortex-m0plus", tmp_path / "m0"),
                               "cortex-m0plus")
    assert {"__aeabi_fmul", "__aeabi_fadd"} <= mcu.soft_float_helpers(m0)


def test_emulated_outputs_equal_the_host_build(paper, emulator: mcu.Emulator) -> None:
    spec, out, ctl = paper
    rng = np.random.default_rng(7)
    mpqp = formulate(spec)
    deepest = deepest_of(out, limit=2)
    thetas = np.vstack([realistic_thetas(spec, mpqp, 14, rng), uniform_thetas(mpqp, 4, rng),
                        deepest])
    gain = spec.mpc.horizon_s / spec.mpc.degree
    yaws = rng.uniform(-np.pi, np.pi, size=len(thetas))
    for theta, yaw in zip(thetas, yaws, strict=True):
        status, z = ctl.solve(theta)
        run = emulator.solve(theta)
        assert run.status == status == 0
        assert np.allclose(run.outputs, z, rtol=1e-5, atol=1e-5 * np.abs(z).max())
        call = mcu.StepInput.from_theta(theta, gain, yaw)
        host = command_vector(ctl.step(call.position, call.velocity, call.yaw, call.reference))
        run = emulator.run(call)
        assert run.status == 0
        assert np.allclose(run.outputs, host, rtol=1e-5, atol=1e-5 * np.abs(host).max())
        assert 500 < run.instructions < 100_000
    # refusals: the same status and the same hover command / zero z
    for theta in (np.full(12, 2000.0), np.r_[np.nan, np.zeros(11)]):
        status, z = ctl.solve(theta)
        run = emulator.solve(theta)
        assert run.status == status < 0 and np.array_equal(run.outputs, z)
    call = mcu.StepInput((5000.0, 0.0), (0.0, 0.0), 0.0, tuple(range(8)))
    host_command = ctl.step(call.position, call.velocity, call.yaw, call.reference)
    run = emulator.run(call)
    assert run.status == host_command.status == -2
    assert np.array_equal(run.outputs, command_vector(host_command))


@pytest.mark.slow
def test_fixed_point_build_needs_no_float_and_matches_the_host(tmp_path: Path) -> None:
    source = REPO / "examples" / "paper_fixed.toml"
    if not source.exists():
        pytest.skip("no fixed-point example spec")
    data = paper_dict()
    data["codegen"]["real"] = "fixed"
    spec = parse_spec(data, source=str(source))
    solution = solved(spec)
    out = write_directory(render_files(build_tree(solution, spec), spec),
                          tmp_path / "fixed")
    ctl = load(out)
    assert ctl.report.fixed is not None
    bound = ctl.report.fixed.error_bound  # the C arithmetic's bounds against the exact law
    gain = spec.mpc.horizon_s / spec.mpc.degree
    rng = np.random.default_rng(11)
    thetas = np.vstack([realistic_thetas(spec, formulate(spec), 8, rng),
                        deepest_of(out, limit=2)])
    for name in ARM_TARGETS:
        objects = mcu.compile_objects(out, name, tmp_path / name)
        assert not mcu.soft_float_helpers(mcu.undefined_symbols(objects, name))
        emulator = mcu.Emulator(out, name, workdir=tmp_path / f"{name}-elf")
        for theta in thetas:
            status, z = ctl.solve(theta)
            call = mcu.StepInput.from_theta(theta, gain, float(rng.uniform(-np.pi, np.pi)))
            host = ctl.step(call.position, call.velocity, call.yaw, call.reference)
            run, step = emulator.solve(theta), emulator.run(call)
            assert run.status == status == 0 and step.status == host.status == 0
            if name == "cortex-m4f":  # int64 accumulators, as on the host: the same integers
                assert np.array_equal(run.outputs, z)
                assert np.array_equal(step.outputs, command_vector(host))
            else:                     # int32 accumulators (no 32x32->64 multiply)
                z_tol = bound.narrow.solve_z_m + bound.wide.solve_z_m
                a_tol = bound.narrow.step_first_move_mps2 + bound.wide.step_first_move_mps2
                assert np.abs(run.outputs - z).max() <= z_tol
                assert np.abs(step.outputs[:2] - host.accel).max() <= a_tol


def test_deepest_thetas_take_the_longest_walks(paper, emulator: mcu.Emulator) -> None:
    spec, out, _ = paper
    tree = load_tree(out / "empc.empc")
    deepest = deepest_of(out)
    depths = [tree.tables[b.table].depth for b in tree.blocks]
    for theta in deepest:
        assert tree.in_domain(theta)
        assert mcu.path_lengths(tree, theta) == depths
        assert mcu.path_lengths(tree, theta.astype(np.float32).astype(float)) == depths
    realistic = realistic_thetas(spec, formulate(spec), 10, np.random.default_rng(1))
    assert all(max(mcu.path_lengths(tree, th)) <= max(depths) for th in realistic)
    worst = max(emulator.solve(th).instructions for th in deepest)
    assert worst >= max(emulator.solve(th).instructions for th in realistic)


IT_SOURCE = """\
    .syntax unified
    .thumb
    .text
    .global it_test
    .type it_test, %function
    .thumb_func
it_test:
    cmp r0, #0
    itete eq
    moveq r0, #1
    movne r0, #2
    addeq r0, r0, #3
    addne.w r0, r0, #400
    bx lr
"""


def test_it_block_with_a_failing_condition_is_counted_whole(tmp_path: Path) -> None:
    target = mcu.TARGETS["cortex-m4f"]
    (tmp_path / "it.s").write_text(IT_SOURCE)
    mcu.linker_script(tmp_path / "emu.ld", entry="it_test", driver="*(.text.none)")
    elf = tmp_path / "it.elf"
    subprocess.run([target.cc, *target.arch_flags, "-nostdlib", "-e", "it_test", "-T",
                    str(tmp_path / "emu.ld"), str(tmp_path / "it.s"), "-o", str(elf)],
                   check=True, capture_output=True)
    listing = subprocess.run([f"{target.tool_prefix}objdump", "-d", str(elf)], check=True,
                             capture_output=True, text=True).stdout
    body = listing.split("<it_test>:")[1]
    static = len(re.findall(r"^\s+[0-9a-f]+:\t", body, flags=re.M))
    assert static == 7      # cmp, itete, four conditional instructions, bx lr
    machine = mcu.Machine(elf, target)
    for r0, result in ((0, 4), (1, 402)):  # either way two of the four conditions fail
        assert machine.call("it_test", registers={"R0": r0}) == static
        assert machine.register("R0") == result
        assert machine.call("it_test", registers={"R0": r0}, correct_it=False) == static - 2
        assert machine.call("it_test", registers={"R0": r0}, by_block=True) == static


def test_it_block_lengths() -> None:
    assert [mcu.it_block_length(0xBF00 | m) for m in (0x8, 0x4, 0xC, 0x2, 0x1, 0xF)] == [
        1, 2, 2, 3, 4, 4]
    assert mcu.it_block_length(0xBF00) == 0 and mcu.it_block_length(0xBF10) == 0  # NOP, YIELD
    assert mcu.it_block_length(0x4770) == 0                                      # bx lr
    assert mcu.thumb_size(bytes([0x00, 0xF5, 0xC8, 0x70]), 0) == 4               # add.w
    assert mcu.thumb_size(bytes([0x70, 0x47]), 0) == 2                           # bx lr


def test_missing_toolchain_is_one_line(paper, tmp_path: Path) -> None:
    _, out, _ = paper
    missing = dataclasses.replace(mcu.TARGETS["cortex-m4f"], cc="arm-none-eabi-gcc-missing")
    with pytest.raises(BuildError, match="arm-none-eabi-gcc-missing: not found") as info:
        mcu.compile_objects(out, missing, tmp_path)
    assert "\n" not in str(info.value)
    (tmp_path / "broken").mkdir()
    for name in ("empc.h", "empc_data.c", "report.json"):
        shutil.copy(out / name, tmp_path / "broken" / name)
    (tmp_path / "broken" / "empc.c").write_text("int empc_solve(void) { return x; }\n")
    with pytest.raises(BuildError, match=r"compiling .*empc\.c for cortex-m4f: "
                                         r"arm-none-eabi-gcc failed") as info:
        mcu.compile_objects(tmp_path / "broken", "cortex-m4f", tmp_path / "objects")
    assert "\n" not in str(info.value)


def boot(elf: Path, cpu: int) -> dict[str, object]:
    """Run a firmware ELF from its reset vector to idle, deliver one tick, report."""
    arm = unicorn.arm_const
    symbols = mcu.elf_symbols(elf, "cortex-m4f")
    image = subprocess.run(["arm-none-eabi-objcopy", "-O", "binary", str(elf), "/dev/stdout"],
                           check=True, capture_output=True).stdout
    vectors = struct.unpack_from("<16I", image)
    uc = unicorn.Uc(unicorn.UC_ARCH_ARM, unicorn.UC_MODE_THUMB, cpu=cpu)
    uc.mem_map(0, 1 << 20)
    uc.mem_map(mcu.RAM_BASE, 128 << 10)
    uc.mem_map(0xE000E000, 0x1000)  # the system control space, as plain memory
    uc.mem_write(0, image)
    steps: list[int] = []
    uc.hook_add(unicorn.UC_HOOK_CODE, lambda *args: steps.append(1), None,
                symbols["empc_step"], symbols["empc_step"])

    def word(address: int) -> int:
        return int(struct.unpack("<I", uc.mem_read(address, 4))[0])

    uc.reg_write(arm.UC_ARM_REG_SP, vectors[0])
    uc.emu_start(vectors[1], 0, 0, 100_000)  # reset, then the idle loop (WFI: a no-op)
    seen = {"vectors": vectors, "symbols": symbols, "rvr": word(0xE000E014),
            "csr": word(0xE000E010), "cpacr": word(0xE000ED88),
            "impure_ptr": word(symbols["_impure_ptr"]), "steps_before": len(steps)}
    uc.mem_write(symbols["tick_flag"], struct.pack("<I", 1))  # what SysTick does
    uc.emu_start(uc.reg_read(arm.UC_ARM_REG_PC) | 1, 0, 0, 200_000)
    seen.update(steps_after=len(steps), tick_flag=word(symbols["tick_flag"]),
                status=word(symbols["actuator_status"]),
                thrust=struct.unpack("<f", uc.mem_read(symbols["actuator_thrust"], 4))[0])
    return seen


@pytest.mark.slow
def test_firmware_builds_boots_and_steps_on_a_tick(paper, tmp_path: Path) -> None:
    """`make -C firmware` (on a copy), then boot each ELF from its vector table."""
    empc_gen = Path(sys.executable).parent / "empc-gen"
    if not empc_gen.exists():
        pytest.skip("empc-gen is not installed next to the interpreter")
    firmware = shutil.copytree(REPO / "firmware", tmp_path / "firmware",
                               ignore=shutil.ignore_patterns("build"))
    proc = subprocess.run(["make", "-C", str(firmware), f"EMPC_GEN={empc_gen}",
                           f"SPEC_M4F={PAPER_TOML}", f"SPEC_M0PLUS={PAPER_TOML}"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("firmware.elf") >= 4  # linked and sized, per target
    arm = unicorn.arm_const
    for name, target in (("m4f", "cortex-m4f"), ("m0plus", "cortex-m0plus")):
        # the firmware compiles the controller with the flags it was measured with
        measured = json.loads((firmware / "build" / name / "controller" / "report.json"
                               ).read_text())["target"]
        assert measured["name"] == target and measured["instructions"]["step_worst"] > 0
        main_c = [line for line in proc.stdout.splitlines() if line.endswith(
            f"main.c -o build/{name}/main.o")]
        assert len(main_c) == 1 and " ".join(measured["cflags"]) in main_c[0]
        cost = (firmware / "build" / name / "controller" / "empc_cost.h").read_text()
        assert (f"#define EMPC_COST_INSTRUCTIONS_STEP {measured['instructions']['step_worst']}\n"
                in cost)
    for name, cpu in (("m4f", arm.UC_CPU_ARM_CORTEX_M4), ("m0plus", arm.UC_CPU_ARM_CORTEX_M0)):
        seen = boot(firmware / "build" / name / "firmware.elf", cpu)
        vectors, symbols = seen["vectors"], seen["symbols"]
        assert vectors[0] == symbols["_estack"]
        assert vectors[1] == symbols["reset_handler"] | 1
        assert vectors[15] == symbols["systick_handler"] | 1
        assert seen["rvr"] == 16_000_000 // 50 - 1 and seen["csr"] == 7     # SysTick at 50 Hz
        assert seen["cpacr"] == (0xF << 20 if name == "m4f" else 0)         # the FPU, M4F only
        assert seen["impure_ptr"] != 0 and seen["steps_before"] == 0        # .data copied
        assert seen["steps_after"] == 1 and seen["tick_flag"] == 0          # one step per tick
        # Both built from the float32 paper spec: the reference is the window of main.c's
        # path (the paper's cubic) at t = 0, the state zero: the host's step on the same.
        _, _, ctl = paper
        ctl.init()
        path = [(np.array([[0.0, 40.0, 60.0, 100.0], [0.0, 0.0, 20.0, 20.0]]), 25.0)]
        status, reference = ctl.reference_window(path, 0.0)
        expected = ctl.step([0.0, 0.0], [0.0, 0.0], 0.0, reference).thrust
        assert status == 0 and expected > 9.9                                 # not hover
        assert seen["status"] == 0 and seen["thrust"] == pytest.approx(expected, rel=1e-5)


def test_emulated_reference_window_equals_the_host(paper, emulator) -> None:
    """The same C on the core and on the host, inside, across and past a 3-segment end."""
    spec, _, ctl = paper
    rng = np.random.default_rng(4)
    m = spec.mpc.reference_degree
    for _ in range(6):
        segments = [(rng.uniform(-30, 30, (2, int(rng.integers(1, m + 2)))),
                     float(rng.uniform(1.0, 4.0))) for _ in range(3)]
        for t in (0.3, segments[0][1] - 1.0, sum(d for _, d in segments) - 0.5, 30.0):
            run = emulator.reference_window(segments, t)
            status, host = ctl.reference_window(segments, t)
            assert run.status == status == 0
            assert np.allclose(run.outputs, host, rtol=0, atol=2e-5 * 30), (t, run.outputs - host)
            assert 0 < run.instructions < 200_000     # Cortex-M0+: soft float
    assert emulator.reference_window([(np.zeros((2, m + 2)), 1.0)], 0.0).status == -4


def test_offset_free_step_on_the_core_at_the_deepest_walks(tmp_path: Path) -> None:
    """With [disturbance]: the emulated step holds the primed estimate (theta's d) and
    returns the law's first move there; the instruction count includes the estimator."""
    import tomllib

    data = tomllib.loads((REPO / "examples" / "paper_offset_free.toml").read_text())
    spec = parse_spec(data, "offset_free")
    solution = solved(spec)
    tree = build_tree(solution, spec)
    out = write_directory(render_files(tree, spec), tmp_path / "of")
    emulator = mcu.Emulator(out, "cortex-m4f")
    assert emulator.n_disturbance == 2
    gain = spec.mpc.horizon_s / spec.mpc.degree
    thetas = deepest_of(out, limit=4)
    assert np.any(np.abs(np.asarray(thetas)[:, -2:]) > 0.1)      # the walks use d
    for theta in thetas:
        call = mcu.StepInput.from_theta(theta, gain, 0.4, n_disturbance=2)
        run = emulator.run(call)
        theta32 = np.asarray(theta, dtype=np.float32).astype(float)
        status, move = tree.first_move(theta32)
        bound = tree.rounding_bound(theta32, 2.0**-24)[tree.move]
        assert run.status == status == 0
        assert np.all(np.abs(run.outputs[:2] - move) <= 20 * bound + 1e-9)
        assert run.instructions > 0
