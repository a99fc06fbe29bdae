"""``python -m posevox``: the command line."""

from posevox.cli.main import main

raise SystemExit(main())
