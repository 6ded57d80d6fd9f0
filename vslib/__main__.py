"""``python -m vslib``: the same as the ``vslib`` command."""

import sys

from vslib.cli import main

sys.exit(main())
