"""deepterra: terrain classification and wheel-slip estimation for ground robots.

Layers, each importing only the ones before it:
data -> features -> models -> evaluation -> report -> studies -> app -> cli.
"""

__version__ = "0.1.0"


def main() -> None:
    """The command line, ``deepterra``: what an entry point below it (``python -m deepterra.ros``) calls, so no
    module imports the command line from a floor beneath it. Imported when called: the package stays light."""
    from .cli import main as cli_main

    cli_main()
