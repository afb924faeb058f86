#!/usr/bin/env bash
# System packages the test suite uses beside Python: clang (a second compiler, libFuzzer),
# cppcheck (static analysis), arm-none-eabi-gcc and newlib (the Cortex-M builds, the
# firmware, the instruction counts). Installs what is missing where it can (root with
# apt-get); otherwise prints what is missing and the command that gets it. Never fails:
# the tests that need a missing tool skip and say why.
set -u
packages=()
command -v clang >/dev/null 2>&1 || packages+=(clang)
command -v cppcheck >/dev/null 2>&1 || packages+=(cppcheck)
command -v arm-none-eabi-gcc >/dev/null 2>&1 || packages+=(gcc-arm-none-eabi)
[ -d /usr/lib/arm-none-eabi/newlib ] || packages+=(libnewlib-arm-none-eabi)
if [ ${#packages[@]} -eq 0 ]; then
  echo "deps: clang, cppcheck, arm-none-eabi-gcc and newlib are installed"
  exit 0
fi
command="apt-get install -y ${packages[*]}"
if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "deps: installing ${packages[*]}"
  if apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
      "${packages[@]}" >/dev/null; then
    exit 0
  fi
  echo "deps: apt-get failed; the tests that need ${packages[*]} will skip"
  exit 0
fi
echo "deps: missing ${packages[*]}; the tests that need them will skip. To install:"
echo "  sudo $command"
exit 0
