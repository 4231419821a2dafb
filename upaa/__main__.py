"""`python -m upaa`: the same command line as `upaa`."""

import sys

from upaa.services.cli import main

sys.exit(main())
