"""The ground: the MAVLink 2 ground link, its telemetry, and the radio node GND that relays
the link's commands as GND_CMD frames."""
