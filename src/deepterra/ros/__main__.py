"""``python -m deepterra.ros --model M [--ros-args ...]``: the node, as ``deepterra ros run``."""

import sys

import deepterra

sys.argv = ["deepterra", "ros", "run", *sys.argv[1:]]
deepterra.main()
