"""Tools beside the flight path: the fault-injection UDP proxy."""
