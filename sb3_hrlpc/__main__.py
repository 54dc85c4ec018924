"""``python -m sb3_hrlpc`` is the ``hrlpc`` command."""

import sys

from sb3_hrlpc.cli import main

sys.exit(main())
