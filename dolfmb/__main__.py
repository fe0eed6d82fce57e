"""``python -m dolfmb ...``: the same as the ``dolfmb`` command."""

import sys

from dolfmb.cli import main

if __name__ == "__main__":
    sys.exit(main())
