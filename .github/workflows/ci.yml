# CI for forks: the same `make test` as .ci/run (unit tests, bus tests over udp_host,
# bus tests over real SocketCAN vcan0). On a runner whose kernel has vcan the vcan stage runs
# natively; otherwise tools/vcan_vm/test_vcan.sh runs it in a User-Mode Linux guest with vcan
# (Debian's user-mode-linux). See docs/ci.md.
name: ci

on:
  push:
  pull_request:
  workflow_dispatch:

jobs:
  test:
    runs-on: ubuntu-latest
    timeout-minutes: 60
    steps:
      - uses: actions/checkout@v4

      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"

      - name: vcan kernel module (native SocketCAN where the runner allows it)
        run: |
          sudo modprobe vcan \
            || { sudo apt-get update -q \
                 && sudo apt-get install -y -q "linux-modules-extra-$(uname -r)" \
                 && sudo modprobe vcan; } \
            || echo "no vcan on this runner: make test-vcan takes the User-Mode Linux route"
          lsmod | grep -w vcan || true

      - name: Debian/Ubuntu packages for the vcan stage
        run: sudo apt-get install -y -q can-utils || true

      - name: make test
        env:
          PY: python3
        run: make test

      - name: keep the vcan run folder (candump.log, pytest output)
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: vcan-run
          path: runs/vcan-*
          if-no-files-found: ignore
