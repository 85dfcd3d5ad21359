"""The CAN bus's physics: what the boards' controllers and the wire do to the frames.

- ``frames``: a frame bit by bit: its length with its real stuff bits and CRC-15, the worst case;
- ``controller``: a board's CAN controller: its transmit buffers and its fault confinement;
- ``model``: lockstep's modelled bus: arbitration, timing, faults at the wire;
- ``segment``: the lockstep's segment: the model, the boards' controllers, the summary's figures;
- ``realtime``: a real-time node's controller over a transport with no bus timing of its own;
- ``timing``: the worst-case response time analysis and the messages' deadlines;
- ``busload``: the nominal bus load of the CAN matrix;
- ``report``: the timing table of ``escooter-sil dbc --timing``.
"""
