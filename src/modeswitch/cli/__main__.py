import sys

from modeswitch.cli import main

sys.exit(main())
