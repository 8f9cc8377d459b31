"""``python -m eigenspace`` runs the benchmark (same as ``python -m eigenspace.bench``)."""

from .bench import main

raise SystemExit(main())
