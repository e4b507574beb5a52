# SAFE-GIL onboard policy: a Crazyflie out-of-tree app.
#
#   safegil export out/run --onnx out/policy.onnx --c out/policy_c     # from the repository root
#   make -C firmware_policy CRAZYFLIE_BASE=/path/to/crazyflie-firmware POLICY_C=$PWD/out/policy_c
#   safegil flash firmware_policy/build/cf2.bin --uri radio://0/80/2M/E7E7E7E7E7   (or: make cload)
#
# The firmware uses Kbuild: Kbuild and src/Kbuild list what is built; app-config enables the
# app layer. See docs/onboard_policy.md.

CRAZYFLIE_BASE ?= ../../crazyflie-firmware
# $(CURDIR), not $(PWD): `make -C firmware_policy` does not change the PWD variable.
OOT := $(CURDIR)
OOT_CONFIG := $(CURDIR)/app-config

# Folder written by `safegil export --c`: its three files are copied into src/ before building.
POLICY_C ?=
POLICY_FILES := policy.h policy.c policy_weights.c

ifneq ($(POLICY_C),)
  $(foreach f,$(POLICY_FILES),$(if $(wildcard $(POLICY_C)/$(f)),,$(error $(POLICY_C)/$(f) missing: run `safegil export RUN_DIR --c $(POLICY_C)` first)))
  $(shell cp $(addprefix $(POLICY_C)/,$(POLICY_FILES)) src/)
endif

ifeq ($(filter clean,$(MAKECMDGOALS)),)
  ifeq ($(wildcard src/policy.c),)
    $(error no generated policy in src/: run `safegil export RUN_DIR --c out/policy_c` and then `make POLICY_C=$$PWD/../out/policy_c`)
  endif
  ifeq ($(wildcard $(CRAZYFLIE_BASE)/tools/make/oot.mk),)
    $(error CRAZYFLIE_BASE=$(CRAZYFLIE_BASE) is not a crazyflie-firmware checkout (no tools/make/oot.mk); pass CRAZYFLIE_BASE=/path/to/crazyflie-firmware)
  endif
endif

include $(CRAZYFLIE_BASE)/tools/make/oot.mk
