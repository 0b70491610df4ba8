"""``python -m safeacc``: the ``safeacc`` command (:func:`safeacc.cli.main.main`)."""

import sys

from safeacc.cli.main import main

sys.exit(main())
