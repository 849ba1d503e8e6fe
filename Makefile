# Micro-EDOARD HIL bench. Two commands for a new user: `make demo` and `make test`.
# Both create .venv and install what they need (Debian packages only for the vcan stage).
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
# Workers of the bus stage (make test-bus-udp): 4 (its tests mostly wait on paced runs: the CPU
# was 40-48 % idle through the stage with 3, 4 and 5). Measured on one host within the hour
# (2026-12-25, 07:40-08:14 UTC, load 2-4): 3 workers 630 s with verify one session at a time
# (main then); 4 workers and verify --jobs 2 475 s (the two changes together: not measured
# apart), 5 workers 476 s: beyond 4 the stage waits on the
# exclusive tests (conftest EXCLUSIVE) and its longest tests, not on workers. Each worker has a
# network namespace of its own (hil_tests/worker_netns.py; docs/ci.md, "Stage 2's time").
PYTEST_BUS_WORKERS ?= 4
# PYTEST_ARGS: more pytest options for the unit, bus-udp and browser runs (e.g. --durations=0).
PYTEST_ARGS ?=
xdist = $(if $(filter 0,$(1)),,-n $(1) --dist loadgroup --no-loadscope-reorder)
XDIST := $(call xdist,$(PYTEST_WORKERS))
XDIST_BUS := $(call xdist,$(PYTEST_BUS_WORKERS))

.PHONY: demo test venv fsw-c test-install test-unit test-bus-udp test-browser test-vcan clean help

help:
	@echo "make demo   - create .venv, install, run the main job (closed loop, Rerun view, summary)"
	@echo "make test   - install what the tests need and run them: unit, bus over udp_host (host-only), bus over real vcan"
	@echo "make test-unit | test-bus-udp | test-browser | test-vcan - one part of make test"
	@echo "make test-install - what make test installs first (venv, fsw-c, Debian packages), timed apart"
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

# Everything the test stages need besides the venv, installed when missing (Debian packages
# through apt-get, as root or password-less sudo): stress-ng (the load tests' CPU hog),
# can-utils (candump, the vcan stage's independent recorder), and when the host kernel cannot
# make a vcan, user-mode-linux (the vcan stage's guest kernel, with vcan.ko); gcc for fsw-c;
# chromium for the browser test. `make test` times this apart from the tests.
test-install: $(STAMP) fsw-c
	@bash tools/vcan_vm/test_vcan.sh --install
	@bash tools/ensure_chromium.sh

# The vcan and browser stages run beside the bus stage when EDT_VCAN_PARALLEL=1 (the default),
# one after the other in the background: they start once the unit stage has passed (numba's
# cache is then warm: the guests load what the host compiled) and hold the bus stage's
# exclusive lock shared while they run (EDT_TEST_LOCK_DIR: no EXCLUSIVE test runs beside the
# guests or Chromium; those come last in the bus stage); their output goes to
# .pytest-tmp/beside.log and is printed when they end. The lock is the background shell's own
# (9>&-: no process the stages leave behind can keep it). EDT_VCAN_PARALLEL=0: bus, browser, vcan
# one after the other (docs/ci.md, "Stages 2b and 3 beside stage 2").
EDT_VCAN_PARALLEL ?= 1
export EDT_TEST_LOCK_DIR := $(PYTEST_TMP)
test: $(STAMP)
	@t0=$$(date +%s); $(MAKE) --no-print-directory test-install || exit 1; \
	start=$$(date +%s); echo "== install (venv, fsw-c, Debian packages) took $$((start - t0)) s"; \
	stage() { local t=$$(date +%s); $(MAKE) --no-print-directory $$1; local rc=$$?; \
	          echo "== $$1 took $$(( $$(date +%s) - t )) s (exit $$rc)"; return $$rc; }; \
	mkdir -p $(PYTEST_TMP); \
	stage test-unit; host_rc=$$?; beside_pid=; \
	if [ $$host_rc = 0 ] && [ "$(EDT_VCAN_PARALLEL)" = 1 ]; then \
	    rm -f $(PYTEST_TMP)/beside.rc $(PYTEST_TMP)/beside.locked; \
	    { exec 9>>$(PYTEST_TMP)/exclusive.lock; flock -s 9; touch $(PYTEST_TMP)/beside.locked; rc=0; \
	      stage test-vcan 9>&- || rc=1; stage test-browser 9>&- || rc=1; echo $$rc > $(PYTEST_TMP)/beside.rc; \
	    } > $(PYTEST_TMP)/beside.log 2>&1 & \
	    beside_pid=$$!; \
	    for i in $$(seq 100); do [ -e $(PYTEST_TMP)/beside.locked ] && break; sleep 0.1; done; \
	    echo "== test-vcan and test-browser run beside the bus stage (their log: $(PYTEST_TMP)/beside.log)"; \
	    [ $$host_rc = 0 ] && stage test-bus-udp; host_rc=$$?; \
	    wait $$beside_pid; cat $(PYTEST_TMP)/beside.log; beside_rc=$$(cat $(PYTEST_TMP)/beside.rc 2>/dev/null || echo 1); \
	elif [ $$host_rc = 0 ]; then \
	    stage test-bus-udp && stage test-browser; host_rc=$$?; \
	    stage test-vcan; beside_rc=$$?; \
	else beside_rc=1; fi; \
	echo "== make test: the tests took $$(( $$(date +%s) - start )) s (the install aside)"; \
	[ $$host_rc = 0 ] && [ $$beside_rc = 0 ]

test-unit: $(STAMP) fsw-c
	@echo "== unit and physics tests (host)"
	@mkdir -p $(PYTEST_TMP)
	$(BIN)/python -m pytest -q $(XDIST) --durations=10 --basetemp=$(PYTEST_TMP)/unit $(PYTEST_ARGS) -m "not bus and not vm" hil_tests

# The bus tests run in a network namespace of their own (loopback only) where the machine
# allows it (root): nothing a test does can reach a network (tools/netns_run.sh).
test-bus-udp: $(STAMP) fsw-c
	@echo "== bus tests over udp_host (host-only multicast on loopback)"
	@mkdir -p $(PYTEST_TMP)
	EDT_TEST_BUS=udp_host bash tools/netns_run.sh $(BIN)/python -m pytest -q $(XDIST_BUS) --durations=10 --basetemp=$(PYTEST_TMP)/bus-udp $(PYTEST_ARGS) -m "bus and not browser" hil_tests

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
	rm -rf $(VENV) build .build *.egg-info .pytest_cache .pytest-tmp .hypothesis .cache/numba
	find bench firmware_sim protocols -name "*.nbi" -o -name "*.nbc" | xargs -r rm -f
