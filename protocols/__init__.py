"""Wire formats and bus access for the bench CAN bus (the DBC is the single source of truth)."""
