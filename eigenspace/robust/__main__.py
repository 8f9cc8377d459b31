"""``python -m eigenspace.robust``: the robust-locate timing, ``python -m eigenspace.bench --case robust``."""

import sys

from ..bench import main

raise SystemExit(main(["--case", "robust", *sys.argv[1:]]))
