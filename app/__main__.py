"""``python -m app`` runs the ``eigenservo`` command line."""

import sys

from app.cli import main

sys.exit(main())
