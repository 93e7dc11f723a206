"""``python -m hpfc_hil.cli``: the ``hpfc`` command."""

import sys

from hpfc_hil.cli import main

sys.exit(main())
