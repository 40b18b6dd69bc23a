"""The multirotor model behind ``sitl --model multirotor``: a vectorised rigid-body engine.

Modules, each pure numpy over all vehicles at once (arrays of shape (N, 3), (N, 4)):
``presets`` (airframes and their sources), ``rigid_body`` (6-DOF body, rotors, drag, ground),
``mixer`` (PX4-style normalised allocation with desaturation), ``cascade`` (PX4's position →
velocity → thrust-vector controller), ``attitude_rate`` (PX4's attitude P and rate PID),
``wind`` (steady wind + Dryden turbulence), ``wake`` (rotor downwash), ``sensing`` (the
position estimate's GNSS/EKF error) and ``engine`` (the fleet-wide step that ties them).
"""
