"""``python -m scslam.cli``: the ``scslam`` command."""

import sys

from scslam.cli import main

sys.exit(main())
