"""``python -m tracegen`` (and ``torchrun -m tracegen``) run the CLI."""

import sys

from tracegen.cli import main

sys.exit(main())
