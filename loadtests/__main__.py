"""``python -m loadtests``: see :mod:`loadtests.cli`."""

from loadtests.cli import main

raise SystemExit(main())
