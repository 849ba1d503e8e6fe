# Micro-EDOARD HIL bench. Two commands for a new user: `make demo` and `make test`.
# Both create .venv and install what they need (Debian packages only for the vcan micro-VM).
SHELL := /bin/bash
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export PYTHONUNBUFFERED := 1
# pytest's temporary folders per checkout: the default /tmp/pytest-of-<user> is shared by every
# checkout on the machine, and a run there deletes the old basetemps another run still uses.
PYTEST_TMP := $(CURDIR)/.pytest-tmp
# Workers per pytest run (pytest-xdist). hil_tests/conftest.py keeps the tests that share a
# module's run on one worker and hands out the long ones first. PYTEST_WORKERS=0: one process.
PYTEST_WORKERS ?= 2
# PYTEST_ARGS: more pytest options for the unit, bus-udp and browser runs (e.g. --durations=0).
PYTEST_ARGS ?=
XDIST := $(if $(filter 0,$(PYTEST_WORKERS)),,-n $(PYTEST_WORKERS) --dist loadgroup --no-loadscope-reorder)

.PHONY: demo test venv fsw-c test-unit test-bus-udp test-browser test-vcan clean help

help:
	@echo "make demo   - create .venv, install, run the main job (closed loop, Rerun view, summary)"
	@echo "make test   - install what the tests need and run them: unit, bus over udp_host (host-only), bus over real vcan"
	@echo "make test-unit | test-bus-udp | test-browser | test-vcan - one part of make test"
	@echo "make fsw-c  - build the C flight software .build/edt-fsw-c (firmware_sim/c) with Debian's gcc"

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	@touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m bench.demo

# The C flight software (firmware_sim/c/README.md) and its test library, in .build/ (ignored by
# git): Debian's gcc installed when missing (tools/ensure_gcc.sh), the codec generated from
# protocols/edt.dbc at build time with the venv's cantools.
fsw-c: $(STAMP)
	@bash tools/ensure_gcc.sh
	@$(MAKE) --no-print-directory -s -C firmware_sim/c all BUILD=$(CURDIR)/.build PY=$(CURDIR)/$(BIN)/python

# The tests compile numba code for a generic x86-64 CPU into the cache the vcan micro-VM reads:
# the guest's emulated CPU differs from the host's, and numba keys its cache on the CPU, so with
# the host's own CPU name every kernel would be compiled again under TCG (minutes each).
# jitcache (bench/ and firmware_sim/ run it on import) uses a subdirectory of it keyed by the
# compiled code's sources, so a changed callee can never load a stale kernel.
test test-unit test-bus-udp test-browser test-vcan: export NUMBA_CPU_NAME := generic
test test-unit test-bus-udp test-browser test-vcan: export NUMBA_CACHE_DIR := $(CURDIR)/.cache/vcan-vm/rw/numba

# The vcan micro-VM's python images (disk-bound, ~1 min) are built in the background during
# the host stages (test_vcan.sh --prepare; its log in .cache/vcan-vm/prepare.log); test-vcan
# waits for that build and finds them current.
test: $(STAMP)
	@start=$$(date +%s); \
	mkdir -p .cache/vcan-vm && { bash tools/vcan_vm/test_vcan.sh --prepare > .cache/vcan-vm/prepare.log 2>&1 & } ; \
	$(MAKE) --no-print-directory test-unit && \
	$(MAKE) --no-print-directory test-bus-udp && \
	$(MAKE) --no-print-directory test-browser && \
	host_end=$$(date +%s) && echo "== host part took $$((host_end - start)) s" && \
	$(MAKE) --no-print-directory test-vcan && \
	end=$$(date +%s) && echo "== vcan part took $$((end - host_end)) s; make test took $$((end - start)) s"

test-unit: $(STAMP) fsw-c
	@echo "== unit and physics tests (host)"
	@mkdir -p $(PYTEST_TMP)
	$(BIN)/python -m pytest -q $(XDIST) --durations=10 --basetemp=$(PYTEST_TMP)/unit $(PYTEST_ARGS) -m "not bus and not vm" hil_tests

# The bus tests run in a network namespace of their own (loopback only) where the machine
# allows it (root): nothing a test does can reach a network (tools/netns_run.sh).
test-bus-udp: $(STAMP) fsw-c
	@echo "== bus tests over udp_host (host-only multicast on loopback)"
	@mkdir -p $(PYTEST_TMP)
	EDT_TEST_BUS=udp_host bash tools/netns_run.sh $(BIN)/python -m pytest -q $(XDIST) --durations=10 --basetemp=$(PYTEST_TMP)/bus-udp $(PYTEST_ARGS) -m "bus and not browser" hil_tests

# The dashboard in a real browser: Debian's chromium (installed here if missing) driven by
# Playwright (a test extra) on the web viewer of a short run's recording, on 127.0.0.1.
test-browser: $(STAMP)
	@echo "== the dashboard in headless Chromium"
	@mkdir -p $(PYTEST_TMP)
	bash tools/ensure_chromium.sh
	EDT_TEST_BUS=udp_host bash tools/netns_run.sh $(BIN)/python -m pytest -q --durations=5 --basetemp=$(PYTEST_TMP)/browser $(PYTEST_ARGS) -m "browser" hil_tests

test-vcan: $(STAMP) fsw-c
	@echo "== bus tests over real SocketCAN vcan0"
	bash tools/vcan_vm/test_vcan.sh

clean:
	rm -rf $(VENV) build .build *.egg-info .pytest_cache .pytest-tmp .hypothesis .cache/vcan-vm/rw/numba .cache/numba
	find bench firmware_sim protocols -name "*.nbi" -o -name "*.nbc" | xargs -r rm -f
