# The tune space of the CANopen configs at 250 Hz (bench canopen's second rate, the drives' SYNC
# every 4 ms) with the drives' one-period command lag, run through the machine's predictor:
# `arcsync tune --config configs/canopen-virtual.yaml --space configs/tune-canopen-250.yaml
# --budget 300 --trials 30 --seed 0 --workers 2`.  Every family runs the config at 250 Hz; the best
# point is what `bench canopen` applies at 250 Hz (server/bench/canopen.py RATE_TUNING).
# Units as in reference.yaml: mm, s, V.
generation: 16
sampler: tpe

gains:
  k_v_s_mm: {low: 0.03, high: 0.6, scale: log}          # V·s/mm (bench's 0.15)
  gamma_theta1: {low: 4.0e-6, high: 4.0e-4, scale: log}
  gamma_theta2: {low: 4.0e-5, high: 4.0e-3, scale: log}
  gamma_d: {low: 0.2, high: 20.0, scale: log}
  epsilon_theta1: {low: 4.0, high: 2000.0, scale: log}   # V·mm/s (bench's 128)
  epsilon_theta2: {low: 160.0, high: 80000.0, scale: log} # (bench's 5120)
  epsilon_d: {low: 16.0, high: 8000.0, scale: log}       # (bench's 512)
  observer_bandwidth_hz: {low: 8.0, high: 35.0, scale: log}   # Hz (bench's 25; 2ωTs < 2 at 250 Hz: < 40 Hz)
  kp_1_s: {low: 10.0, high: 80.0, scale: log}
  ks_1_s: {low: 0.0, high: 60.0, scale: linear}

families:                          # each with command_lag_cycles 1 (hal.kind canopen)
  - name: canopen-draw             # the config's draw
    overrides: {sample_period_s: 0.004}
  - name: issue-draw
    overrides:
      sample_period_s: 0.004
      plant.theta_draw_range: [1.0, 2.2]
      plant.coulomb_range_v: [0.2, 0.6]
  - name: heavy
    overrides:
      sample_period_s: 0.004
      plant.theta_draw_range: [1.8, 2.2]
      plant.coulomb_range_v: [0.4, 0.6]
  - name: light
    overrides:
      sample_period_s: 0.004
      plant.theta_draw_range: [0.4, 0.6]
      plant.coulomb_range_v: [0.02, 0.1]
  - name: back-and-forth           # a second trajectory: the bench's moves, out and back, 3 s
    overrides:
      sample_period_s: 0.004
      trajectory.targets_mm: null
      trajectory.back_and_forth: {distance_mm: 30.0, move_s: 1.0, dwell_s: 0.5, repeats: 1}
      observe_s: 3.2

objective:
  quantile: 0.95
  saturation_mm: 1.0
  at_bound_mm: 0.1
  relative_to: pid
  aggregate: {mean: 1.0, worst: 1.0}

holdout:
  trials: 300                      # the lagged loop steps in Python (vectorised over trials)
