# The tune space of the CANopen configs at their own rate, 500 Hz, with the drives' one-period
# command lag (a CiA 402 drive applies its RPDO at the next SYNC; the families run the machine's
# predictor over that lag, as the live loop does): `arcsync tune --config
# configs/canopen-virtual.yaml --space configs/tune-canopen.yaml --budget 300 --trials 30 --seed 0
# --workers 2`.  250 Hz has a space of its own (tune-canopen-250.yaml): the observer and the robust
# term need other values there.  Units as in reference.yaml: mm, s, V.
generation: 16
sampler: tpe

gains:
  k_v_s_mm: {low: 0.05, high: 1.0, scale: log}          # V·s/mm (shipped 0.3)
  gamma_theta1: {low: 4.0e-6, high: 4.0e-4, scale: log}
  gamma_theta2: {low: 4.0e-5, high: 4.0e-3, scale: log}
  gamma_d: {low: 0.2, high: 20.0, scale: log}
  epsilon_theta1: {low: 1.0, high: 500.0, scale: log}    # V·mm/s (shipped 32: 16 × the 1 kHz value)
  epsilon_theta2: {low: 40.0, high: 20000.0, scale: log} # (shipped 1280)
  epsilon_d: {low: 4.0, high: 2000.0, scale: log}        # (shipped 128)
  observer_bandwidth_hz: {low: 15.0, high: 70.0, scale: log}  # Hz (shipped 50; 2ωTs < 2 at 500 Hz: < 80 Hz)
  kp_1_s: {low: 10.0, high: 80.0, scale: log}
  ks_1_s: {low: 0.0, high: 60.0, scale: linear}

families:                          # each with command_lag_cycles 1 (hal.kind canopen)
  - name: canopen-draw             # the config's draw
  - name: issue-draw
    overrides:
      plant.theta_draw_range: [1.0, 2.2]
      plant.coulomb_range_v: [0.2, 0.6]
  - name: heavy
    overrides:
      plant.theta_draw_range: [1.8, 2.2]
      plant.coulomb_range_v: [0.4, 0.6]
  - name: light
    overrides:
      plant.theta_draw_range: [0.4, 0.6]
      plant.coulomb_range_v: [0.02, 0.1]
  - name: back-and-forth           # a second trajectory: the bench's moves, out and back, 3 s
    overrides:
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
