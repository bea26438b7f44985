"""python -m gnc_meta: the gnc-meta command."""

from gnc_meta.cli.main import app

app(prog_name="gnc-meta")
