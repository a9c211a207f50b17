"""``python -m jgppn``: the ``jgppn`` command (:mod:`jgppn.commands`)."""

import sys

from jgppn.commands import main

if __name__ == "__main__":
    sys.exit(main())
