"""The rig's protocol logic with no I/O: the codec of the CAN contract, the run's state
machine (``driver``) and the record rule (``recorder``). Frames and time in, frames out;
nothing here touches a bus, a clock, a thread or a file."""
