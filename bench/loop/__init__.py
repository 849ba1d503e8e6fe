"""The closed loop: plant process, pacing, supervision, recording and the live Rerun view."""
