"""``python -m affordgen_cli``: the same as the ``affordgen`` console script."""

from affordgen_cli import main

raise SystemExit(main())
