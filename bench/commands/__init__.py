"""One module per ``edt-bench`` subcommand; each exposes ``add_arguments`` and ``run``."""
