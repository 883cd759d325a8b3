#!/usr/bin/env bash
# Cross-compilation smoke of the portable cores with Debian's bare-metal toolchains:
#   GAP8 core (gap8/core + common) for RV32IMC, the GAP8's base ISA: freestanding (no libc), no floating-point
#     helper may be linked in; api_check linked with picolibc and, if qemu-system-riscv32 is installed, run.
#   STM32 core (stm32/core + common) for the Crazyflie's Cortex-M4F: no double-precision helper may be linked
#     in (the FPU is single precision); api_check linked with newlib-nano.
# Usage: firmware_app/cross_smoke.sh [BUILD_DIR]
# Exit status: 0 all good; 1 a build, check or run failed; 77 a toolchain is missing (the message says which
# Debian packages provide it).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
out=${1:-$(mktemp -d)}
mkdir -p "$out"
flags=(-std=c99 -Wall -Wextra -pedantic -Werror -Wshadow -Wconversion -Wno-sign-conversion -Wdouble-promotion)
picolibc_specs=/usr/lib/picolibc/riscv64-unknown-elf/picolibc.specs

missing() { echo "cross_smoke: $1 missing (apt-get install $2)" >&2; exit 77; }
command -v riscv64-unknown-elf-gcc >/dev/null || missing riscv64-unknown-elf-gcc gcc-riscv64-unknown-elf
[ -f "$picolibc_specs" ] || missing "$picolibc_specs" picolibc-riscv64-unknown-elf
command -v arm-none-eabi-gcc >/dev/null || missing arm-none-eabi-gcc gcc-arm-none-eabi
[ -n "$(arm-none-eabi-gcc -print-file-name=libc_nano.a | grep /)" ] || missing newlib-nano libnewlib-arm-none-eabi

echo "== GAP8 core, rv32imc/ilp32, freestanding"
rv=(riscv64-unknown-elf-gcc "${flags[@]}" -march=rv32imc -mabi=ilp32 -O2 -I"$here/gap8/core" -I"$here/common")
"${rv[@]}" -ffreestanding -c "$here/gap8/core/cfk_net.c" -o "$out/cfk_net.rv32.o"
"${rv[@]}" -ffreestanding -c "$here/common/cfk_msg.c" -o "$out/cfk_msg.rv32.o"
if riscv64-unknown-elf-nm -u "$out/cfk_net.rv32.o" "$out/cfk_msg.rv32.o" \
   | grep -E '__(add|sub|mul|div|neg|fix|float|extend|trunc|cmp|eq|ne|lt|le|gt|ge|unord)[sdt]f'; then
  echo "cross_smoke: the GAP8 core uses floating point (GAP8 has no FPU)" >&2; exit 1
fi
riscv64-unknown-elf-size "$out/cfk_net.rv32.o" "$out/cfk_msg.rv32.o"

echo "== GAP8 api_check, rv32imc + picolibc"
"${rv[@]}" --specs="$picolibc_specs" --oslib=semihost --crt0=semihost \
  -Wl,--defsym=__flash=0x80000000,--defsym=__flash_size=0x100000,--defsym=__ram=0x80100000,--defsym=__ram_size=0x80000 \
  "$here/gap8/core/cfk_net.c" "$here/common/cfk_msg.c" "$here/gap8/core/api_check.c" -o "$out/api_check.rv32.elf"
if command -v qemu-system-riscv32 >/dev/null; then
  timeout 60 qemu-system-riscv32 -machine virt -cpu rv32 -bios none -display none -monitor none -serial none \
    -semihosting-config enable=on,target=native -kernel "$out/api_check.rv32.elf" </dev/null
  echo "api_check ran under qemu-system-riscv32: ok"
else
  echo "api_check linked; not run (no qemu-system-riscv32: apt-get install qemu-system-misc)"
fi

echo "== STM32 core, Cortex-M4F (hard float, single precision)"
arm=(arm-none-eabi-gcc "${flags[@]}" -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard -Os -fno-math-errno
     -I"$here/stm32/core" -I"$here/common")
"${arm[@]}" -c "$here/stm32/core/cfk_servo.c" -o "$out/cfk_servo.m4.o"
"${arm[@]}" -c "$here/stm32/core/cfk_track.c" -o "$out/cfk_track.m4.o"
"${arm[@]}" -c "$here/common/cfk_msg.c" -o "$out/cfk_msg.m4.o"
if arm-none-eabi-nm -u "$out/cfk_servo.m4.o" "$out/cfk_track.m4.o" "$out/cfk_msg.m4.o" | grep -E '__aeabi_d|__aeabi_[fi]2d|__aeabi_l2d'; then
  echo "cross_smoke: the STM32 core computes in double precision (software-emulated on the Cortex-M4F)" >&2
  exit 1
fi
"${arm[@]}" --specs=nano.specs --specs=nosys.specs "$here/stm32/core/cfk_servo.c" "$here/stm32/core/cfk_track.c" \
  "$here/common/cfk_msg.c" \
  "$here/stm32/core/api_check.c" -lm -o "$out/api_check.m4.elf"
arm-none-eabi-size "$out/cfk_servo.m4.o" "$out/cfk_track.m4.o" "$out/cfk_msg.m4.o"
echo "cross_smoke: ok"
