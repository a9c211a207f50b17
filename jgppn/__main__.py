"""``python -m jgppn``: the ``jgppn`` command (:mod:`jgppn.cli.commands`)."""

import sys

from jgppn.cli.commands import main

if __name__ == "__main__":
    sys.exit(main())
