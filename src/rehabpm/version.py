"""The package's version, in a module of its own so that any layer may read it.

The one home of the version: the build reads it from here (``[tool.hatch.version]``), so
an installed package and a checkout report the same, and neither asks git.
"""

__version__ = "0.1.0"
