#!/usr/bin/env bash
# make fuzz: libFuzzer under ASan and UBSan against each kind of generated controller,
# RUNS inputs each (default two million). Needs clang with its runtime (Debian's clang).
set -euo pipefail
RUNS=${RUNS:-2000000}
ROOT=$(cd "$(dirname "$0")/.." && pwd)
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
for build in "real=float32" "real=float64" "outputs=first_move" "real=fixed" "real=fixed-narrow"; do
  key=${build%%=*}; value=${build#*=}; flags=""
  sed -e "s/^real = .*/real = \"${value%-narrow}\"/" "$ROOT/examples/paper.toml" > "$WORK/spec.toml"
  if [ "$key" = outputs ]; then
    sed -i -e "s/^rate_hz = 50/rate_hz = 50\noutputs = \"first_move\"/" -e 's/^real = .*/real = "float32"/' "$WORK/spec.toml"
  fi
  case "$value" in
    fixed) flags="-DCTL_FIXED -DCTL_ACCEL_Q16=196608" ;;           # |a| <= 3 m/s^2 in Q16
    fixed-narrow) flags="-DCTL_FIXED -DCTL_ACCEL_Q16=196608 -DEMPC_WIDE=0" ;;
  esac
  rm -rf "$WORK/c"
  "$ROOT/.venv/bin/empc-gen" build "$WORK/spec.toml" -o "$WORK/c" > /dev/null 2>&1
  # shellcheck disable=SC2086
  clang -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all \
    -DCTL_HEADER='"empc_internal.h"' -DCTL_PREFIX=empc_ -DCTL_TABLES=empc_tables -DCTL_N_THETA=12 \
    -DCTL_N_Z=6 $flags -I "$WORK/c" "$ROOT/tests/c/fuzz_controller.c" "$WORK/c/empc.c" \
    "$WORK/c/empc_data.c" -lm -o "$WORK/fuzz"
  (cd "$WORK" && ./fuzz -runs="$RUNS" -max_len=256 2>&1 | grep -E "^Done|ERROR|SUMMARY" | sed "s/^/$build: /")
done
# The stateful API (tests/c/fuzz_stateful.c): flights of up to 64 steps on one state, and
# hostile segments for the reference window; 2-D with the estimator and a delay, 3-D with
# the ramp estimator and the lag (which do not go with a delay), and 3-D in fixed point
# (both accumulator widths) with the constant estimator and a delay.
for example in paper_offset_free helix helix-fixed helix-fixed-narrow; do
  source=${example%%-*}; flags=""
  delay='s/^rate_hz = 50/rate_hz = 50\nmeasurement_delay_ticks = 1/'
  [ "$example" = helix ] && delay='s/^$//'
  sed -e 's/^name = .*/name = "empc"/' -e "$delay" "$ROOT/examples/$source.toml" > "$WORK/spec.toml"
  if [ "$source" != "$example" ]; then   # fixed point: no ramp, no lag
    sed -i -e '/^accel_lag_s/d' -e '/^lead_s/d' -e '/^model = "ramp"/d' \
      -e 's/^real = .*/real = "fixed"/' "$WORK/spec.toml"
    flags="-DCTL_FIXED -DCTL_ACCEL_MAX=6.0"   # the helix's largest |acceleration bound|
    [ "$example" = helix-fixed-narrow ] && flags="$flags -DEMPC_WIDE=0"
  fi
  rm -rf "$WORK/c"
  "$ROOT/.venv/bin/empc-gen" build "$WORK/spec.toml" -o "$WORK/c" > "$WORK/build.log" 2>&1 \
    || { echo "$example: the build failed:"; cat "$WORK/build.log"; exit 1; }
  # shellcheck disable=SC2086
  clang -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all \
    -DCTL_HEADER='"empc_internal.h"' -DCTL_PREFIX=empc_ -DCTL_UPPER=EMPC -DCTL_TABLES=empc_tables \
    $flags -I "$WORK/c" "$ROOT/tests/c/fuzz_stateful.c" "$WORK/c/empc.c" "$WORK/c/empc_data.c" -lm \
    -o "$WORK/fuzz_stateful"
  (cd "$WORK" && ./fuzz_stateful -runs="$RUNS" -max_len=4096 2>&1 | grep -E "^Done|ERROR|SUMMARY" \
    | sed "s/^/$example stateful: /")
done
