"""deepterra: terrain classification and wheel-slip estimation for ground robots.

Layers, each importing only the ones before it:
data -> features -> models -> evaluation -> report -> studies -> app -> cli.
"""

__version__ = "0.1.0"
