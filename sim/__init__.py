"""Closed loop: the vehicle flies its plan in a world that differs from the forecast,
senses obstacles, replans, and campaigns of many trials prove how often it arrives safely.

- :mod:`sim.config`: the scenario's "uncertainty", "sensor", "replan", "simulation"
  sections (validated, with defaults).
- :mod:`sim.truth`: the true world of a trial, drawn from its seed.
- :mod:`sim.guidance`, :mod:`sim.sensor`: line-of-sight path following; sensing and
  Kalman tracking of obstacles.
- :mod:`sim.replan`: the one adapter to the planner (mission plan and replans).
- :mod:`sim.mission`, :mod:`sim.trial`: a mission built once per process; one trial
  flown closed and open loop.
- :mod:`sim.campaign`: many trials as Dask tasks.

See docs/closed_loop.md.
"""
