"""Entry point: python -m flowssc_ref.train (see cli.py)."""

import sys

from .cli import main

sys.exit(main())
