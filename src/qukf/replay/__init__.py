"""Replay: the estimators on a logged flight, on the log's own time line.

log (:mod:`qukf.logs`) -> stream (:mod:`.stream`) -> run (:mod:`.run`) -> outputs
(:mod:`.outputs`, figures :mod:`.figures`), with the calibration (:mod:`.calibration`); the
command line is :mod:`qukf.commands.replay`.

    qukf replay LOG [--format acsl|bag|csv|ulog] [--vehicle NAME|FILE|from-log [--mass-kg M]] [--mocap FILE]
                    [--topics FILE] [--stamps header|receive] [--calibrate T0:T1 | --calibrate auto |
                    --calibration FILE] [--tune off|auto] [--estimators NAME,...] [--sensors NAME,...]
                    [--window T0:T1 ...] [--config FILE] [--out DIR] [--no-progress] [--export-mcap FILE]

Times are in seconds from the log's first sample (:attr:`qukf.logs.FlightLog.time_origin`).

What is fed to the estimators
-----------------------------
* **Measurements**: the log's ``attitude``, ``position`` and ``rate`` streams and its IMU,
  ``accelerometer`` and ``gyro`` (:mod:`.fused`: ``--sensors``, by default every one the log
  has; the IMU's biases are random-walk states of the model), each sample at its own time
  stamp, through the asynchronous API (:meth:`~qukf.estimators.Estimator.update`): samples of
  several sensors with the same time stamp are fused together in one update, the others as
  they come, so sensors at different rates (an IMU at 250 Hz to 1 kHz beside a pose at tens
  of Hz) are fused as they arrive. A repeated (stale) sample is not a measurement: it is
  skipped (the estimate is only predicted over it) and counted; a sample with a NaN field is
  dropped and counted. ``velocity`` stays in the stream but is not fused (no velocity sensor
  unit exists yet).
* **Input** ``u = [F_b, M_b]`` (body), held from each input sample until the next (zero-order
  hold), from the first of: ``rotor_thrust`` (N per rotor, clipped to ``[0, thrust_max_n]``
  of each rotor: a log of the allocation's requests leaves the motors' range when they
  saturate; through the vehicle's effectiveness matrix), ``motor_command`` (PX4's normalised
  commands clipped to 0..1, times each rotor's ``thrust_max_n``: a linear thrust model, PX4's
  own with ``THR_MDL_FAC`` 0 and jMAVSim's), ``thrust_torque`` (total thrust along body z and
  three torques). The rows clipped are counted. The vehicle's rotor count must match the log's. The calibration
  (:mod:`qukf.replay.calibration`) is applied to it and its drag replaces the vehicle's.
* **Discretisation**: every prediction runs over its own interval (``predict_to(t, u)``), so a
  log at irregular rates is integrated on its own time line.
* **Initial state**: at the first instant every fused pose sensor has had a valid sample, from the
  latest sample of each (:func:`~qukf.estimators.initial_state`), the velocity from the log's
  ``velocity`` stream when it has one there (else zero), the wrench zero, ``P0`` configured.

Per-update history (:class:`History`): the wrench and each sensor's NIS after every update
(what the statistics and the self-check are taken on), and a full record (the state, the
wrench's covariance, the innovations) of one update in ``--record-every`` N, so that the
memory of a long log's replay stays bounded (the default keeps every update of a flight up to
about 15 minutes at 100 Hz, for one estimator).

Outputs in DIR (written aside and moved in, never half-written): ``timeseries.npz``,
``replay.json`` (:func:`summary`), ``calibration.json`` when a calibration is used, and the
figures of :mod:`qukf.replay.figures`. With ``--export-mcap FILE``, also the estimates as an
MCAP file of ROS 2 messages for Foxglove and PlotJuggler (:mod:`.mcap_export`, the ``bags``
extra).

``qukf simulate --export-csv FILE`` (:func:`export_csv`) writes a simulated run in the CSV
schema (:mod:`qukf.logs.csvlog`), with the measured input the estimators got and the true
wrench: replaying it gives the in-loop estimator's numbers again.
"""
