"""``python -m vpp4dc`` runs the CLI."""

from vpp4dc.cli import main

raise SystemExit(main())
