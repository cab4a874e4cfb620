"""``python -m rcm_drake.cli``: the command line."""
from rcm_drake.cli import main

raise SystemExit(main())
