"""The wiring every command needs: a run's configuration (:mod:`.config`:
:class:`~qukf.runs.config.RunConfig`), one run of the closed loop with the estimators in it and
beside it (:mod:`.run`: :func:`~qukf.runs.run.make_run_estimator`,
:func:`~qukf.runs.run.run_scenario`), its metrics
(:mod:`.metrics`, :mod:`.report`), its outputs (:mod:`.outputs`, figures :mod:`.figures`), the
IMU feed (:mod:`.imu_feed`), the fixed-lag smoothed series (:mod:`.smoothed_estimates`) and the
compiled closed loop (:mod:`.closed_loop`).

This is the layer that joins the simulation and the controllers (:mod:`qukf.sim`,
:mod:`qukf.control`) to the estimators (:mod:`qukf.estimators`); the commands, the replay, the
evaluations and the studies sit above it.
"""
