"""Tools on any bus and any log: ``dump`` (frames like candump), ``replay`` (reading a log back
strictly, playing it onto a bus or into one board) and the board ``contract`` (what a board
must send and receive, from the DBC)."""
