"""``python -m felis.cli``: the ``felis`` command, as the console script runs it."""

import sys

from felis.cli import main

sys.exit(main())
