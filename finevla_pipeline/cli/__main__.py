"""``python -m finevla_pipeline.cli``: the ``finevla`` command."""

import sys

from finevla_pipeline.cli import main

sys.exit(main())
