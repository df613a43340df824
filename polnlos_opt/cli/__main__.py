"""``python -m polnlos_opt.cli``: the same as ``polnlos``."""

import sys

from .main import main

sys.exit(main())
