"""What touches the world: the loops that own the bus and the clock, the frame log, files
written whole, record files, stop signals, the settling check's worker thread."""
