"""The vehicle process: loop and clock, estimator, modes, control, thrust allocation, links.

May import ``hal`` and ``mission``; never ``sim_bridge``.

Subpackages: ``modes`` (MANUAL … AUTO, GUIDED, SURFACE, SURFTRAK and the mission runner),
``control`` (the hold loops, track guidance, stopping points, the speed that fits), ``health``
(the thruster monitor, effectiveness fit, fault isolation, excitation, the thruster state and
their merge into the allocator's mask), ``links`` (the MAVLink face, ground-station links,
streams, commands, signing, tlogs).

Modules: ``vehicle`` (the loop), ``snapshot`` (the record it publishes each step, which the
links and the loop log read), ``vehicle_commands`` (the commander: arming, modes, pilot input,
missions, motor test, the failsafes' actions), ``seams`` (the loop's protocols), ``build`` (the
one place parts are assembled), ``__main__`` (the command line), ``params`` (the parameter
registry), ``sensors`` (the sensor link in: ``SensorReceiver``), ``estimator`` and ``kalman``
and ``attitude`` (navigation), ``rangefinder`` (the downward rangefinder's readings, SURFTRAK's
seabed), ``allocation`` and ``allocation_config`` and ``priority_kernel`` (thrust allocation,
its parameters, its compiled saturated blocks), ``thrust_limit`` (the word when a DOF is cut),
``failsafe`` and ``fence``, ``joystick`` (the buttons), ``events`` (what the pilot hears),
``result`` (a command's answer), ``loop_log`` and ``plot_log`` (the loop log and its plots),
``allocation_demo`` (the paper's example).
"""
