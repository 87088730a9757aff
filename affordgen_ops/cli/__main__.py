"""``python -m affordgen_ops.cli``: the same as the ``affordgen`` console script."""

from affordgen_ops.cli import main

raise SystemExit(main())
