"""Sub-commands of the ``splatrig`` CLI (see :mod:`splatrig.cli`)."""
