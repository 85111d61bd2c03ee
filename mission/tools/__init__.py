"""Ground-station tools: what a person runs against a vehicle, and the scenario runs.

Imports ``hal`` and the mission library (``mission.items``, ``files``, ``geodesy``,
``protocol``, ``store``), which never imports this package; ``autopilot`` and ``sim_bridge``
only as processes it launches.

- ``cli``: ``python -m mission`` (upload, download, mode, arm, param, monitor, run, campaign…);
- ``ground``: the ground side of MAVLink (``VehicleLink``: heartbeat, commands, missions, params);
- ``monitor``: the live one-line view of a vehicle;
- ``param_file``: parameter files (MAVProxy / Mission Planner format);
- ``scenario``: run scenarios (the shipped ones in ``scenarios/``) and their validation;
- ``runner``: one scenario run: simulator and autopilot processes, the mission flown, scored;
- ``results``, ``fault_names``: scoring a run from its truth file and its events;
- ``plots``, ``report``, ``compare``: a run's plots and summary, runs side by side;
- ``campaign``: many runs on a process pool or a Dask cluster.
"""
