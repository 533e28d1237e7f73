"""`python -m hulc2_app.cli` (how the Train tab starts training jobs)."""

import sys

from hulc2_app.cli import main

sys.exit(main())
