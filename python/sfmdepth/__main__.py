"""``python -m sfmdepth`` = the ``sfmdepth`` command."""

import sys

from .cli import main

sys.exit(main())
