"""``python -m modeswitch``: the same as the ``modeswitch`` command."""

from modeswitch.cli import main

raise SystemExit(main())
