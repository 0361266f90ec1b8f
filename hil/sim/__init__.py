"""Simulation without a bus: the one closed-loop core (sample-and-hold, loop delay), batch runs
and their metrics, parameter sweeps, and the plant's open-loop step response."""
