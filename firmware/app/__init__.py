"""Control algorithms of the master and motor boards; no I/O, explicit state, ``step(dt, ...)``."""
