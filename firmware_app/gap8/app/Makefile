# cfkit inference app for the AI-deck's GAP8 (GAP SDK 3.8+ with PMSIS, FreeRTOS).
#
# In Bitcraze's docker image, from this directory:
#   docker run --rm -v $(realpath ../../..):/module -w /module/firmware_app/gap8/app bitcraze/aideck \
#     bash -c 'source /gap_sdk/configs/ai_deck.sh && make clean all CFK_MODEL_DIR=/module/deploy/led-p-30 \
#              CPX_LIB=/module/aideck-gap8-examples/lib/cpx'
#   cfloader flash BUILD/GAP8_V2/GCC_RISCV_FREERTOS/target.board.devices.flash.img deck-bcAI:gap8-fw -w radio://0/80/2M
#
# CFK_MODEL_DIR: the `cfkit export --out` directory (model_int8.h). CPX_LIB: lib/cpx of bitcraze's
# aideck-gap8-examples. CFK_LINK=uart sends results as raw bytes on the UART instead of CPX.
CFK_MODEL_DIR ?= $(CURDIR)/model
CPX_LIB ?= $(CURDIR)/../../../../aideck-gap8-examples/lib/cpx
CFK_LINK ?= cpx
NUM_CORES ?= 8

io = uart
PMSIS_OS = freertos

APP = cfk_gap8
APP_SRCS += main.c ../core/cfk_net.c ../../common/cfk_msg.c
APP_INC += ../core ../../common $(CFK_MODEL_DIR)
# CFK_HAVE_XPULP: the core's 4-way SIMD dot products (cfk_intrin.h); without it the same integers in plain C.
APP_CFLAGS += -O3 -g -DCFK_HAVE_XPULP -DNUM_CORES=$(NUM_CORES)

ifeq ($(CFK_LINK), uart)
APP_CFLAGS += -DCFK_LINK_UART=1
else
APP_SRCS += $(CPX_LIB)/src/com.c $(CPX_LIB)/src/cpx.c
APP_INC += $(CPX_LIB)/inc
APP_CFLAGS += -DconfigUSE_TIMERS=1 -DINCLUDE_xTimerPendFunctionCall=1
endif

include $(RULES_DIR)/pmsis_rules.mk
