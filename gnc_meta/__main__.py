"""python -m gnc_meta: the gnc-meta command."""

from gnc_meta.cli import run

run()
