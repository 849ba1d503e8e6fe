"""Telemetry plumbing shared by the bench and the flight software: the Rerun side channel.

Two rooms log into one Rerun recording: the plant side (``bench``) and ``edt-fsw``
(``firmware_sim``). What they share lives here, below both of them, so that neither imports
the other:

- :mod:`telemetry.rerun_stream`: the application id, the timelines, the ``--rerun`` sink
  modes, and :class:`~telemetry.rerun_stream.TelemetryWorker`, the bounded queue + thread that
  keeps Rerun off the control path and sends what is queued as columns.
- :mod:`telemetry.rerun_server`: the ``rerun`` CLI as a child process (gRPC server, web viewer
  or native viewer) bound to 127.0.0.1 unless an address is named, on free ports, with Rerun's
  analytics off; and ``rerun rrd optimize`` for the saved parts.

Import rule: this package may import ``protocols`` and third-party packages, never ``bench``
or ``firmware_sim``; both of those may import it. The ``rerun`` SDK itself is imported lazily,
inside the functions that log, so an ``edt-fsw --rerun off`` never loads it.
"""
