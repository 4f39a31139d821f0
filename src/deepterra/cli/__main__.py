"""``python -m deepterra.cli …``: the command line, as ``deepterra …``."""

from . import main

main()
