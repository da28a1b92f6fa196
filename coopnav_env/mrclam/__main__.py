"""``python -m coopnav_env.mrclam``: see :mod:`coopnav_env.mrclam.cli`."""

from coopnav_env.mrclam.cli import main

raise SystemExit(main())
