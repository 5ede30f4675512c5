#!/bin/sh
# The real-flight results of docs/replay.md, remade: run from the repository root after `make test`
# (which installs the ulog extra), with the flight logs in ../shared/data/ (see their READMEs):
#   sh examples/replay_evidence.sh
# Each replay writes results/replay-<name>/ (replay.json, calibration.json, timeseries.npz,
# figures) and prints its windows; the figures of docs/replay.md are copied into docs/figures/.
# Nothing here is random: the estimators and the calibration are deterministic.
set -e
Q=".venv/bin/qukf"
X8=../shared/data/acsl-x8
PX4=../shared/data/px4-sitl/sample_px4_events.ulg
NOMINAL="$X8/log_20240613_115633.log --mocap $X8/mocap_log_20240613_115633.log"
PAYLOAD="$X8/log_20240729_163817.log --mocap $X8/mocap_log_20240729_163817.log"
C="--no-progress"  # the defaults for real flights: no configuration file

# 1. The nominal X8: calibrated on one part, judged on another, with and without drag.
$Q replay $NOMINAL $C --out results/replay-x8-nominal-raw --window 16.5:21 --window 20.5:26.5
$Q replay $NOMINAL $C --out results/replay-x8-nominal --calibrate 12:20 --window 16.5:21 --window 20.5:26.5
$Q replay $NOMINAL $C --out results/replay-x8-nominal-nodrag --calibrate 12:20 --no-drag --window 16.5:21 --window 20.5:26.5
$Q replay $NOMINAL $C --out results/replay-x8-nominal-half --calibrate 12:16.5 --window 16.5:21 --window 20.5:26.5
$Q replay $NOMINAL $C --out results/replay-x8-nominal-half-nodrag --calibrate 12:16.5 --no-drag --window 16.5:21 --window 20.5:26.5
# ... and each estimator's fixed-lag smoothed estimate beside it (lag 0.5 s).
$Q replay $NOMINAL $C --out results/replay-x8-nominal-smoothed --calibrate 12:20 --smooth-lag 0.5 --window 16.5:21 --window 20.5:26.5 --no-figures
# 2. The payload flight with the nominal flight's calibration; its first hover found by the rule of --calibrate auto.
$Q replay $PAYLOAD $C --out results/replay-x8-payload-auto --calibrate auto --no-figures
$Q replay $PAYLOAD $C --out results/replay-x8-payload --calibration results/replay-x8-nominal/calibration.json --window 13.88:16.4
# 3. The PX4 flight: jMAVSim's true thrust model, then the log's own CA_ROTOR*_CT, before and after --calibrate auto.
$Q replay $PX4 $C --out results/replay-px4-jmavsim --vehicle jmavsim-quad --window 20:26
$Q replay $PX4 $C --out results/replay-px4-fromlog --vehicle from-log --mass-kg 0.8 --window 20:26
$Q replay $PX4 $C --out results/replay-px4-fromlog-auto --vehicle from-log --mass-kg 0.8 --calibrate auto --window 20:26

cp results/replay-x8-nominal/replay_wrench.png docs/figures/replay_x8_nominal_wrench.png
cp results/replay-x8-nominal/replay_innovations.png docs/figures/replay_x8_nominal_innovations.png
cp results/replay-x8-payload/replay_wrench.png docs/figures/replay_x8_payload_wrench.png
cp results/replay-px4-fromlog-auto/replay_wrench.png docs/figures/replay_px4_fromlog_auto_wrench.png
cp results/replay-x8-nominal/replay_path.png docs/figures/replay_x8_nominal_path.png
