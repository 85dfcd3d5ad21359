"""Transports at the edge: how a board's frames reach the others (python-can buses)."""
