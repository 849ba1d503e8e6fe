"""The ``rerun`` binary and the environment every ``rerun`` child gets.

Both the server (:mod:`telemetry.rerun_server`) and the viewer-page extractor
(:mod:`telemetry.rerun_web`) start the binary; this module is what they share, so that neither
imports the other for it.

Analytics: the binary's analytics pipeline (``re_analytics``, native) is skipped when ``CI``
is set ("Analytics disabled on CI" in its debug log) unless ``FORCE_RERUN_ANALYTICS`` is set;
:func:`rerun_env` sets the first and removes the second.
"""
from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path


def rerun_exe() -> str | None:
    """The ``rerun`` binary of the installed rerun-sdk wheel, else ``rerun`` on PATH."""
    try:
        import rerun_cli
        cand = Path(rerun_cli.__file__).with_name("rerun")
        if cand.exists():
            return str(cand)
    except ImportError:
        pass
    cand = Path(sys.executable).with_name("rerun")
    if cand.exists():
        return str(cand)
    return shutil.which("rerun")


def rerun_env(environ=None) -> dict:
    """The environment for a ``rerun`` child: its analytics off (``CI=1``, see module doc)."""
    env = dict(os.environ if environ is None else environ)
    env["CI"] = "1"
    env.pop("FORCE_RERUN_ANALYTICS", None)
    return env
