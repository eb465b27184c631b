"""``python -m controlmat.cli``: the same as the ``controlmat`` command."""

import sys

from controlmat.cli import main

sys.exit(main())
