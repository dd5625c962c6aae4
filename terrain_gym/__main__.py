"""``python -m terrain_gym``: the ``terrain-gym`` command."""

import sys

from terrain_gym.cli import main

sys.exit(main())
