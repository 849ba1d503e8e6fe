# The C flight software's core (the flight algorithms, fsw_core.h) as a shared library for
# the cross-check tests and the benchmark:  make -C firmware_sim/c core
# -> .build/libedt_fsw_core.so (git-ignored).  The I/O side (main loop, codec, SecOC) builds
# the same FSW_CORE_SRCS into .build/edt-fsw-c (the top-level `make fsw-c`).
# C99, libm only, warnings are errors.
ROOT ?= ../..
BUILD ?= $(ROOT)/.build
CC ?= gcc
FSW_CFLAGS = -std=c99 -Wall -Wextra -Werror -O2 -fPIC
FSW_CORE_SRCS = fsw_config.c fsw_model.c fsw_ekf.c fsw_acq.c fsw_step.c fsw_law.c
FSW_CORE_HDRS = fsw_core.h fsw_internal.h

.PHONY: core
core: $(BUILD)/libedt_fsw_core.so

$(BUILD)/libedt_fsw_core.so: $(FSW_CORE_SRCS) $(FSW_CORE_HDRS) Makefile
	mkdir -p $(BUILD)
	$(CC) $(FSW_CFLAGS) -shared -o $@.tmp $(FSW_CORE_SRCS) -lm
	mv $@.tmp $@
