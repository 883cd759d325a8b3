# cfkit visual-servo app for the Crazyflie 2.1 (out-of-tree app, Kbuild firmware).
#
#   make CRAZYFLIE_BASE=/path/to/crazyflie-firmware            # GAP8 results over CPX (default)
#   make CRAZYFLIE_BASE=/path/to/crazyflie-firmware CFK_LINK=uart   # raw GAP8 UART on UART1, 115200 baud
#   make CRAZYFLIE_BASE=... cload                                  # flash over the radio
#
# The portable core (core/, ../common/) is tested on the host by pytest; see docs/deploy.md.
CRAZYFLIE_BASE ?= ../../../crazyflie-firmware
OOT_CONFIG := $(PWD)/app-config
CFK_LINK ?= cpx

EXTRA_CFLAGS += -I$(PWD)/core -I$(PWD)/../common
ifeq ($(CFK_LINK),uart)
EXTRA_CFLAGS += -DCFK_LINK_UART=1
endif

include $(CRAZYFLIE_BASE)/tools/make/oot.mk
