"""``python -m apfd.sim.fakeap``: the same as ``apfd-fakeap``."""

import sys

from apfd.sim.fakeap.main import main

sys.exit(main())
