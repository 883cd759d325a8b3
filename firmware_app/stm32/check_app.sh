#!/usr/bin/env bash
# Type-check the STM32 app's platform layer (src/) against a crazyflie-firmware tree without building the
# firmware: arm-none-eabi-gcc -fsyntax-only with the firmware's and FreeRTOS's headers, both link modes.
# Usage: firmware_app/stm32/check_app.sh CRAZYFLIE_FIRMWARE_DIR [FREERTOS_KERNEL_DIR]
# (FREERTOS_KERNEL_DIR defaults to the firmware's vendor/FreeRTOS submodule.) A real build is `make` here
# with CRAZYFLIE_BASE set; see docs/deploy.md.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
fw=${1:?usage: check_app.sh CRAZYFLIE_FIRMWARE_DIR [FREERTOS_KERNEL_DIR]}
rtos=${2:-$fw/vendor/FreeRTOS}
stub=$(mktemp -d)
trap 'rm -rf "$stub"' EXIT
# Kconfig generates autoconf.h during a firmware build; an empty one selects every header's defaults.
echo "/* stand-in for the Kconfig-generated autoconf.h */" > "$stub/autoconf.h"
incs=(-I"$stub" -I"$rtos/include" -I"$rtos/portable/GCC/ARM_CM4F" -I"$fw/src/config")
while IFS= read -r dir; do incs+=(-I"$dir"); done < <(find "$fw/src" -type d \( -name interface -o -path "*/interface/*" \))
for link in "" "-DCFK_LINK_UART=1"; do
  arm-none-eabi-gcc -std=gnu11 -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard -Wall -Wextra \
    -Wdouble-promotion -Wno-unused-parameter -fsyntax-only -DSTM32F40_41xxx $link \
    -I"$here/core" -I"$here/../common" "${incs[@]}" "$here/src/cfk_servo_app.c" "$here/src/cfk_cores.c"
  echo "check_app: ok ${link:-(CPX link)}"
done
