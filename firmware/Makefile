# Bare-metal example (main.c): the generated controller at 50 Hz from SysTick.
#   make -C firmware            both targets; run `make` at the top first (it installs .venv)
#   make -C firmware m4f        one target; CPU_HZ=48000000 for another core clock
# Each target generates its controller into build/<target>/controller with empc-gen,
# cross-compiles it and main.c, links build/<target>/firmware.elf and prints the sizes.
# main.c calls empc_step: the spec's name must be "empc".

EMPC_GEN ?= ../.venv/bin/empc-gen
PYTHON ?= $(dir $(EMPC_GEN))python
SPEC_M4F ?= ../examples/paper.toml
SPEC_M0PLUS ?= ../examples/paper_fixed.toml
CPU_HZ ?= 16000000

# Compiler and flags from empc_gen.toolchain, the one place that states them (the same
# flags empc-gen uses to size and count the controller for --target).
TOOLCHAIN = $(PYTHON) -m empc_gen.toolchain
TARGET_m4f := cortex-m4f
TARGET_m0plus := cortex-m0plus
CC = $(shell $(TOOLCHAIN) cc cortex-m4f)
SIZE := arm-none-eabi-size
CFLAGS = $(shell $(TOOLCHAIN) cflags $(TARGET_$@)) -DCPU_HZ=$(CPU_HZ)u
LDFLAGS = $(shell $(TOOLCHAIN) ldflags $(TARGET_$@)) -L.
LDLIBS = $(shell $(TOOLCHAIN) ldlibs $(TARGET_$@))
SPEC_m4f = $(SPEC_M4F)
SPEC_m0plus = $(SPEC_M0PLUS)

OUT = build/$@
COMPILE = $(CC) $(CFLAGS) -I$(OUT)/controller -c

.PHONY: all m4f m0plus clean
all: m4f m0plus

m4f m0plus:
	mkdir -p $(OUT)
	$(EMPC_GEN) build $(SPEC_$@) --force -o $(OUT)/controller
	$(COMPILE) $(OUT)/controller/empc.c -o $(OUT)/empc.o
	$(COMPILE) $(OUT)/controller/empc_data.c -o $(OUT)/empc_data.o
	$(COMPILE) main.c -o $(OUT)/main.o
	$(CC) $(LDFLAGS) -T $@.ld -Wl,-Map=$(OUT)/firmware.map \
	    $(OUT)/main.o $(OUT)/empc.o $(OUT)/empc_data.o $(LDLIBS) -o $(OUT)/firmware.elf
	$(SIZE) $(OUT)/empc.o $(OUT)/empc_data.o $(OUT)/firmware.elf

clean:
	rm -rf build
