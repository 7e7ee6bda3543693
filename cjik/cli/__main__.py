"""``python -m cjik.cli``: the ``cjik`` command."""

import sys

from cjik.cli.main import main

sys.exit(main())
