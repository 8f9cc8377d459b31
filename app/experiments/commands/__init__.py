"""Subcommand modules of the ``eigenservo`` CLI (each: ``add_arguments``, ``run``)."""
