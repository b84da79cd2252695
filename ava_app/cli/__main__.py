"""``python -m ava_app.cli``: the ``ava`` command."""

import sys

from . import main

sys.exit(main())
