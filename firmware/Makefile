# Bare-metal example (main.c): the generated controller at 50 Hz from SysTick.
#   make -C firmware            both targets; run `make` at the top first (it installs .venv)
#   make -C firmware m4f        one target; CPU_HZ=48000000 for another core clock
# Each target generates its controller into build/<target>/controller with empc-gen
# (measured for that target: its header states the stack and worst-case instructions),
# cross-compiles it and main.c, links build/<target>/firmware.elf and prints the sizes.
# main.c calls empc_step: the spec's name must be "empc".

EMPC_GEN ?= ../.venv/bin/empc-gen
SPEC_M4F ?= ../examples/paper.toml
SPEC_M0PLUS ?= ../examples/paper_fixed.toml
CPU_HZ ?= 16000000

# Compilers and flags: empc-gen's own (empc_gen/toolchain.py), the flags it sizes and
# counts the controller with, as make variables EMPC_CC_cortex_m4f, EMPC_CFLAGS_..., ...
TOOLCHAIN_MK := build/toolchain.mk
ifeq ($(filter clean,$(MAKECMDGOALS)),)
$(shell mkdir -p build && $(EMPC_GEN) toolchain --make > $(TOOLCHAIN_MK).new \
        && mv $(TOOLCHAIN_MK).new $(TOOLCHAIN_MK))
-include $(TOOLCHAIN_MK)
ifeq ($(EMPC_CC_cortex_m4f),)
$(error $(EMPC_GEN) toolchain --make gave no compiler; run `make` at the top first (it installs .venv) or pass EMPC_GEN=/path/to/empc-gen)
endif
endif
TARGET_m4f := cortex-m4f
TARGET_m0plus := cortex-m0plus
KEY = $(subst -,_,$(TARGET_$@))
CC = $(EMPC_CC_$(KEY))
SIZE = $(EMPC_SIZE_$(KEY))
CFLAGS = $(EMPC_CFLAGS_$(KEY)) -DCPU_HZ=$(CPU_HZ)u
LDFLAGS = $(EMPC_LDFLAGS_$(KEY)) -L.
LDLIBS = $(EMPC_LDLIBS_$(KEY))
SPEC_m4f = $(SPEC_M4F)
SPEC_m0plus = $(SPEC_M0PLUS)

OUT = build/$@
COMPILE = $(CC) $(CFLAGS) -I$(OUT)/controller -c

.PHONY: all m4f m0plus clean
all: m4f m0plus

m4f m0plus:
	mkdir -p $(OUT)
	$(EMPC_GEN) build $(SPEC_$@) --target $(TARGET_$@) --force -o $(OUT)/controller
	$(COMPILE) $(OUT)/controller/empc.c -o $(OUT)/empc.o
	$(COMPILE) $(OUT)/controller/empc_data.c -o $(OUT)/empc_data.o
	$(COMPILE) main.c -o $(OUT)/main.o
	$(CC) $(LDFLAGS) -T $@.ld -Wl,-Map=$(OUT)/firmware.map \
	    $(OUT)/main.o $(OUT)/empc.o $(OUT)/empc_data.o $(LDLIBS) -o $(OUT)/firmware.elf
	$(SIZE) $(OUT)/empc.o $(OUT)/empc_data.o $(OUT)/firmware.elf

clean:
	rm -rf build
