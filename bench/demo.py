"""``make demo``: the most complete real job that exists in this checkout.

Until the closed loop lands this runs the plant-less TAM frame stream (two processes on the
bench bus) and says so.
"""
import sys

from bench.cli import main

if __name__ == "__main__":
    print("make demo: the closed loop is not built yet; running the plant-less TAM frame "
          "stream decoded by a second process (edt-bench stream-demo).", flush=True)
    sys.exit(main(["stream-demo", "--json"]))
