"""The view: the run's Rerun session, the dashboard's blueprint, and what the plant shows."""
