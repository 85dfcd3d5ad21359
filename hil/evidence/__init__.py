"""What a run leaves, and what it is judged by.

- ``run_folder``: the folders a run, a sweep or a campaign claims, and what it may delete;
- ``recorder``: bus.log and the --record file in lockstep, the tap's log in real time;
- ``states``: states.csv, and the figures of merit read from it;
- ``metrics``: the figures of merit (pitch RMS, settling, push recovery, sensor gaps);
- ``summary``: summary.json, typed, and its table;
- ``verdict``: how a run ended, its exit status and its last line.
"""
