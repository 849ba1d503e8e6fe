"""Errors a user can act on."""


class BenchError(Exception):
    """Printed by the CLI as ``error: <message>`` (traceback only under ``--debug``)."""
