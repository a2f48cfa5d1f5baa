"""``python -m lattice_solid``: the ``lsm`` command line."""
import sys

from .cli import main

sys.exit(main())
