import sys

from apfd.monitor.cli import main

sys.exit(main())
