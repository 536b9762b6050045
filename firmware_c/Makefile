# gimbalgen firmware skeleton: host library (tests, demos) and a Cortex-M4F image.
#   make -C firmware_c m4      image for an STM32F407-class Cortex-M4F (arm-none-eabi-gcc)
#   make -C firmware_c host    host static library + host benchmark + the MAVLink host build
#   make -C firmware_c hil     test image for the emulated board (the same app and generated
#                              objects as m4, on the replay board of hil/) + its host reference
GEN     ?= ../generated/float
BUILD   ?= build
STRICT  := -std=c99 -Wall -Wextra -Wpedantic -Wdouble-promotion -Wfloat-conversion -Wconversion -Werror
# The MAVLink C headers, written at build time by the pinned pymavlink's mavgen from the
# common.xml it ships (no network). -isystem: they are not ours to warn about; the conversion
# helpers compute in double.
PYTHON  ?= $(if $(wildcard ../.venv/bin/python),../.venv/bin/python,python3)
MAVDIR  := $(BUILD)/mavlink
MAVHDR  := $(MAVDIR)/common/mavlink.h
INC     := -Iapp -Imavlink -I$(GEN) -isystem $(MAVDIR) -DMAVLINK_NO_CONVERSION_HELPERS

ARM     ?= arm-none-eabi-
M4CPU   := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard
M4FLAGS := $(M4CPU) $(STRICT) -O3 -ffunction-sections -fdata-sections -fstack-usage -Im4 $(INC)
M4SRC   := $(GEN)/gimbal.c app/gimbal_app.c mavlink/gimbal_mav.c m4/startup.c m4/board_stub.c \
           m4/main.c
M4OBJ   := $(patsubst %.c,$(BUILD)/m4/%.o,$(notdir $(M4SRC)))
ELF     := $(BUILD)/m4/gimbal_fw.elf
# The tick calls gimbal_step_est and gimbal_follow_step; the stand-alone entry points stay in the
# image for `make bench`.
KEEP    := -Wl,--undefined=gimbal_ctrl_step -Wl,--undefined=gimbal_mekf_step \
           -Wl,--undefined=gimbal_step -Wl,--undefined=gimbal_balance

HOSTCC  ?= cc
HOSTOBJ := $(BUILD)/host/gimbal.o $(BUILD)/host/gimbal_app.o $(BUILD)/host/gimbal_mav.o \
           $(BUILD)/host/hal_host.o

.PHONY: all m4 host clean
all: m4 host

vpath %.c $(GEN) app mavlink m4 host

$(MAVHDR):
	@mkdir -p $(BUILD)
	@rm -rf $(MAVDIR).tmp
	@xml=$$($(PYTHON) -c 'import os, pymavlink; print(os.path.join(os.path.dirname(pymavlink.__file__), "dialects", "v20", "common.xml"))') \
	  || { echo "error: pymavlink is needed for the MAVLink headers (pip install -e '.[dev]')"; exit 1; }; \
	  $(PYTHON) -m pymavlink.tools.mavgen --lang C --wire-protocol 2.0 --output $(MAVDIR).tmp $$xml >/dev/null
	@rm -rf $(MAVDIR) && mv $(MAVDIR).tmp $(MAVDIR)

# -MMD -MP: each object also depends on the headers it includes (gimbal.h after a regeneration)
$(BUILD)/m4/%.o: %.c | $(BUILD)/m4 $(MAVHDR)
	$(ARM)gcc $(M4FLAGS) -MMD -MP -c $< -o $@

$(ELF): $(M4OBJ) m4/stm32f4.ld
	$(ARM)gcc $(M4CPU) -T m4/stm32f4.ld -nostartfiles --specs=nano.specs --specs=nosys.specs \
	  -Wl,--gc-sections $(KEEP) -Wl,-Map=$(BUILD)/m4/gimbal_fw.map -o $@ $(M4OBJ) -lm
	@$(ARM)size $@
	@if $(ARM)nm $@ | grep -q ' __aeabi_d'; then \
	  echo "error: double-precision soft-float routines linked:"; $(ARM)nm $@ | grep __aeabi_d; exit 1; \
	else echo "no __aeabi_d* symbol in $@"; fi

m4: $(ELF)

$(BUILD)/host/%.o: %.c | $(BUILD)/host $(MAVHDR)
	$(HOSTCC) $(STRICT) -O2 -fPIC -Ihost $(INC) -MMD -MP -c $< -o $@

$(BUILD)/host/libgimbal_fw.a: $(HOSTOBJ)
	ar rcs $@ $^

$(BUILD)/host/bench_host: host/bench_host.c $(BUILD)/host/gimbal.o
	$(HOSTCC) -std=c99 -O2 -I$(GEN) -o $@ $^ -lm

# the host build with its MAVLink link on a serial device, at 1 kHz of wall time (POSIX)
$(BUILD)/host/mav_host: host/mav_host.c $(HOSTOBJ)
	$(HOSTCC) $(STRICT) -O2 $(INC) -o $@ host/mav_host.c $(filter-out %/hal_host.o,$(HOSTOBJ)) -lm

host: $(BUILD)/host/libgimbal_fw.a $(BUILD)/host/bench_host $(BUILD)/host/mav_host

# The emulated-board test (tests/hil.py): the normal image's objects for the generated code, the
# application tick and the start-up code, linked with the replay board and a semihosting main of
# hil/ instead of m4/board_stub.o and m4/main.o; and the same board and tick built for the host.
HILELF  := $(BUILD)/hil/gimbal_hil.elf
HILOBJ  := $(BUILD)/m4/gimbal.o $(BUILD)/m4/gimbal_app.o $(BUILD)/m4/gimbal_mav.o \
           $(BUILD)/m4/startup.o \
           $(BUILD)/hil/board_replay.o $(BUILD)/hil/main_replay.o $(BUILD)/hil/semihosting.o
HILHOST := $(BUILD)/hil/replay_host
HILHOST_NL := $(BUILD)/hil/replay_host_newlib

.PHONY: hil newlib-tar
hil: $(ELF) $(HILELF) $(HILHOST) $(HILHOST_NL)

$(BUILD)/hil/%.o: hil/%.c hil/board_replay.h hil/semihosting.h | $(BUILD)/hil $(MAVHDR)
	$(ARM)gcc $(M4FLAGS) -Ihil -MMD -MP -c $< -o $@

$(HILELF): $(HILOBJ) m4/stm32f4.ld
	$(ARM)gcc $(M4CPU) -T m4/stm32f4.ld -nostartfiles --specs=nano.specs --specs=nosys.specs \
	  -Wl,--gc-sections -Wl,-Map=$(BUILD)/hil/gimbal_hil.map -o $@ $(HILOBJ) -lm
	@$(ARM)size $@

# The second host reference links the image's own libm: the same newlib release's sources (Debian's
# newlib-source, the release of libnewlib-arm-none-eabi) built for the host, with the fused
# multiply-adds the Arm build contracts (-mfma -ffp-contract=fast: the same contractions). With
# glibc's libm the two runs part at the first differently rounded sinf, and the estimator's
# unobserved heading carries the difference on. The functions that round: sinf, cosf, tanhf
# (expm1f), atan2f, asinf; the rest (sqrtf, floorf, fmodf) are exact in both.
NEWLIB_TAR ?= $(firstword $(wildcard /usr/src/newlib/newlib-*.tar.xz))
HOSTFMA    ?= -mfma

# where those sources are (empty: not installed); the emulated-board test asks this
newlib-tar:
	@echo $(NEWLIB_TAR)

NLDIR   := $(BUILD)/hil/newlib
NLSRC   := math/sf_sin.c math/sf_cos.c math/kf_sin.c math/kf_cos.c math/ef_rem_pio2.c \
           math/kf_rem_pio2.c math/sf_tanh.c common/sf_expm1.c math/wf_atan2.c math/ef_atan2.c \
           math/sf_atan.c math/wf_asin.c math/ef_asin.c math/ef_sqrt.c common/math_errf.c
NLOBJ   := $(patsubst %.c,$(NLDIR)/obj/%.o,$(notdir $(NLSRC)))

$(NLDIR)/.unpacked: | $(BUILD)/hil
	@test -n "$(NEWLIB_TAR)" || { echo "error: the emulated-board test needs newlib's sources: apt-get install newlib-source"; exit 1; }
	@rm -rf $(NLDIR) && mkdir -p $(NLDIR)/obj
	tar -xJf $(NEWLIB_TAR) -C $(NLDIR) --strip-components=1 --wildcards \
	  '*/newlib/libm/math/*' '*/newlib/libm/common/*' '*/newlib/libc/include/*'
	@touch $@

$(NLDIR)/obj/%.o: $(NLDIR)/.unpacked
	$(HOSTCC) -std=gnu99 -O2 $(HOSTFMA) -ffp-contract=fast -fno-builtin -D_IEEE_LIBM -w \
	  -I$(NLDIR)/newlib/libm/common -I$(NLDIR)/newlib/libc/include \
	  -c $(filter %/$*.c,$(addprefix $(NLDIR)/newlib/libm/,$(NLSRC))) -o $@

HOSTREF := hil/replay_host.c hil/board_replay.c $(BUILD)/host/gimbal.o $(BUILD)/host/gimbal_app.o \
           $(BUILD)/host/gimbal_mav.o

# with glibc's libm: the libm of the closed loop the replay was recorded from (the host's cffi
# build), which it reproduces
$(HILHOST): $(HOSTREF) hil/board_replay.h | $(BUILD)/hil
	$(HOSTCC) $(STRICT) -O2 -Im4 -Ihil $(INC) -o $@ $(HOSTREF) -lm

# with the image's libm: the emulated board's reference
$(HILHOST_NL): $(HOSTREF) hil/board_replay.h hil/newlib_host.c $(NLOBJ) | $(BUILD)/hil
	$(HOSTCC) $(STRICT) -O2 -fno-builtin -c hil/newlib_host.c -o $(NLDIR)/obj/newlib_host.o
	$(HOSTCC) $(STRICT) -O2 -Im4 -Ihil $(INC) -o $@ $(HOSTREF) $(NLDIR)/obj/newlib_host.o \
	  $(NLOBJ) -lm

$(BUILD)/hil:
	mkdir -p $@

$(BUILD)/m4 $(BUILD)/host:
	mkdir -p $@

clean:
	rm -rf $(BUILD)

-include $(wildcard $(BUILD)/*/*.d)
