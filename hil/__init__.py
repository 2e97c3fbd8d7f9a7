"""HIL harness: the whole line in SimPy, with the real planner and the real PLC logic in the loop."""
