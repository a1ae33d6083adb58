"""ramprig's rig: orchestration around the identification core (files, CLI, later the bus)."""
