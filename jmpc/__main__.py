import sys

from jmpc.cli import main

sys.exit(main())
