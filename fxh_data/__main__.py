"""``python -m fxh_data``: the same as ``fxh-data``."""

import sys

from fxh_cli.data import main

sys.exit(main())
