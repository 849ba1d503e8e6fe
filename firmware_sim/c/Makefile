# The C flight software (firmware_sim/c/README.md). The top-level `make fsw-c` calls `all` with
# BUILD (the output folder) and PY (a Python with cantools); on its own:
#   make -C firmware_sim/c BUILD=$PWD/.build PY=$PWD/.venv/bin/python
# Targets: fsw-c (.build/edt-fsw-c), test-lib (.build/libedt-fsw-c-test.so: the codec, E2E
# and SecOC for the tests, ctypes), core (.build/libedt_fsw_core.so: the flight algorithms of
# fsw_core.h for their cross-check tests and benchmark). C99, libm only, warnings are errors.
# The codec is generated at build time from protocols/edt.dbc into $(BUILD)/gen/ (never
# committed): cantools generate_c_source (pack/unpack) and gen_signals.py (the signal table).
HERE := $(patsubst %/,%,$(dir $(abspath $(lastword $(MAKEFILE_LIST)))))
ROOT ?= $(abspath $(HERE)/../..)
BUILD ?= $(ROOT)/.build
PY ?= python3
CC ?= gcc
DBC := $(ROOT)/protocols/edt.dbc
GEN := $(BUILD)/gen
OBJ := $(BUILD)/obj
CFLAGS := -std=c99 -Wall -Wextra -Werror -O2
FSW_CFLAGS = $(CFLAGS) -fPIC
CPPFLAGS := -I$(HERE) -I$(GEN)
LDLIBS := -lm

# the flight algorithms (fsw_core.h)
FSW_CORE_SRCS = fsw_config.c fsw_model.c fsw_ekf.c fsw_acq.c fsw_step.c fsw_law.c
FSW_CORE_HDRS = fsw_core.h fsw_internal.h
# the protocol layer (no I/O but the key file), shared by the binary and the test library
PROTO := sha256 e2e codec secoc
GENSRC := edt edt_signals
# the I/O shell: bus, receive rules, the cycle's answer, the command line
APP := $(wildcard $(HERE)/app/*.c)

PROTO_OBJ := $(PROTO:%=$(OBJ)/%.o) $(GENSRC:%=$(OBJ)/gen_%.o)
CORE_OBJ := $(FSW_CORE_SRCS:%.c=$(OBJ)/%.o)
APP_OBJ := $(patsubst $(HERE)/app/%.c,$(OBJ)/app_%.o,$(APP))
PIC_OBJ := $(PROTO:%=$(OBJ)/pic_%.o) $(GENSRC:%=$(OBJ)/pic_gen_%.o) $(OBJ)/pic_harness.o
HEADERS := $(wildcard $(HERE)/*.h $(HERE)/app/*.h) $(GEN)/edt.h $(GEN)/edt_signals.h

.PHONY: all fsw-c test-lib core clean
all: fsw-c test-lib core
fsw-c: $(BUILD)/edt-fsw-c
test-lib: $(BUILD)/libedt-fsw-c-test.so
core: $(BUILD)/libedt_fsw_core.so

$(GEN)/edt.h $(GEN)/edt.c: $(DBC)
	@mkdir -p $(GEN)
	$(PY) -m cantools generate_c_source --database-name edt -o $(GEN) $(DBC) > /dev/null

$(GEN)/edt_signals.h $(GEN)/edt_signals.c: $(DBC) $(HERE)/gen_signals.py
	@mkdir -p $(GEN)
	$(PY) $(HERE)/gen_signals.py $(DBC) $(GEN) edt

$(OBJ)/%.o: $(HERE)/%.c $(HEADERS)
	@mkdir -p $(OBJ)
	$(CC) $(CFLAGS) $(CPPFLAGS) -c $< -o $@
$(OBJ)/gen_%.o: $(GEN)/%.c $(HEADERS)
	@mkdir -p $(OBJ)
	$(CC) $(CFLAGS) $(CPPFLAGS) -c $< -o $@
$(OBJ)/app_%.o: $(HERE)/app/%.c $(HEADERS)
	@mkdir -p $(OBJ)
	$(CC) $(CFLAGS) $(CPPFLAGS) -I$(HERE)/app -c $< -o $@
$(OBJ)/pic_%.o: $(HERE)/%.c $(HEADERS)
	@mkdir -p $(OBJ)
	$(CC) $(CFLAGS) -fPIC $(CPPFLAGS) -c $< -o $@
$(OBJ)/pic_gen_%.o: $(GEN)/%.c $(HEADERS)
	@mkdir -p $(OBJ)
	$(CC) $(CFLAGS) -fPIC $(CPPFLAGS) -c $< -o $@
$(OBJ)/pic_harness.o: $(HERE)/test/harness.c $(HEADERS)
	@mkdir -p $(OBJ)
	$(CC) $(CFLAGS) -fPIC $(CPPFLAGS) -c $< -o $@

$(BUILD)/edt-fsw-c: $(PROTO_OBJ) $(CORE_OBJ) $(APP_OBJ)
	$(CC) $(CFLAGS) -o $@.tmp $^ $(LDLIBS)
	mv $@.tmp $@

$(BUILD)/libedt-fsw-c-test.so: $(PIC_OBJ)
	$(CC) $(CFLAGS) -shared -o $@.tmp $^ $(LDLIBS)
	mv $@.tmp $@

$(BUILD)/libedt_fsw_core.so: $(FSW_CORE_SRCS:%=$(HERE)/%) $(FSW_CORE_HDRS:%=$(HERE)/%) $(HERE)/Makefile
	mkdir -p $(BUILD)
	cd $(HERE) && $(CC) $(FSW_CFLAGS) -shared -o $@.tmp $(FSW_CORE_SRCS) -lm
	mv $@.tmp $@

clean:
	rm -rf $(GEN) $(OBJ) $(BUILD)/edt-fsw-c $(BUILD)/libedt-fsw-c-test.so $(BUILD)/libedt_fsw_core.so
