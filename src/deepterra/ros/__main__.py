"""``python -m deepterra.ros --model M [--ros-args ...]``: the node, as ``deepterra ros run``. The process is handed to
the command line as ``python -m deepterra.cli ros run`` would start it: nothing here imports it from below."""

import runpy
import sys

sys.argv = ["deepterra", "ros", "run", *sys.argv[1:]]
runpy.run_module("deepterra.cli", run_name="__main__", alter_sys=True)
