"""``python -m csglab`` runs the command line (`csglab.cli.main`)."""

from csglab.cli import main

raise SystemExit(main())
