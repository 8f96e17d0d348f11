"""``python -m service`` is the same as the ``ffhflow`` command."""

from service.cli import main

raise SystemExit(main())
