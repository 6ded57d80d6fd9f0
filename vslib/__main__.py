"""``python -m vslib``: the same as the ``vslib`` command."""

from vslib.cli import entry_point

entry_point()
