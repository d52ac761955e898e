"""``python -m rehabpm.cli``: how a distributed run starts its ``rehabpm node`` processes."""

from rehabpm.cli import main

main()
