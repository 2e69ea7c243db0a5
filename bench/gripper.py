"""Gripper command round trips over CAN (socketcand) against the simulated grippers; prints a table.

    .venv/bin/python bench/gripper.py [--n 300] [--busy]

A thin entry over ``tube_exec.gripper.roundtrip`` (which documents the measurement).
"""

import sys

from tube_exec.gripper.roundtrip import main

if __name__ == "__main__":
    args = sys.argv[1:]
    if "--with-sim" not in args and "--port" not in args:
        args = ["--with-sim", *args]
    sys.exit(main(args))
