"""The closed loop: the run itself at the top (the supervisor of ``edt-bench run``, the run
folder, the scenario, lock-step's backpressure) and a room for each of its parts:
``plant_node``, ``recorder``, ``results``, ``ground``, ``view`` (docs/architecture.md)."""
