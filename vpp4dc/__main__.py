"""``python -m vpp4dc`` runs the CLI."""

from .cli import main

raise SystemExit(main())
