# A local refinement of tune-reference.yaml with the paper's sliding surface kept (kp 40, 35, 35 and
# ks 30, 25, 25 1/s): the full space's best point (campaign seed 3, which also moved kp/ks) is the
# start, the bounds a factor 1.6 around it: `arcsync tune --config configs/reference.yaml --space
# configs/tune-reference-local.yaml --budget 48 --trials 40 --seed 5 --workers 2`.
generation: 16                     # candidates asked from the optimiser at a time (never the worker count)
sampler: tpe                       # tpe (Optuna's TPE, multivariate) | random

gains:                             # a factor 1.6 either side of the full space's best point (log)
  k_v_s_mm: {low: 0.184, high: 0.471, scale: log}
  gamma_theta1: {low: 7.1e-06, high: 1.818e-05, scale: log}
  gamma_theta2: {low: 0.004642, high: 0.01188, scale: log}
  gamma_d: {low: 1.542, high: 3.947, scale: log}
  epsilon_theta1: {low: 11.19, high: 28.66, scale: log}
  epsilon_theta2: {low: 104.9, high: 268.6, scale: log}
  epsilon_d: {low: 21.31, high: 54.56, scale: log}
  observer_bandwidth_hz: {low: 44.68, high: 114.4, scale: log}
  # kp_1_s, ks_1_s: the paper's (tests/server/test_config.py holds the reference to them).

families:                          # overrides are config keys (dotted) on the family's config
  - name: reference                # the config's own draw: θ 0.7-1.4 × nominal, Coulomb 0.1-0.4 V
    weight: 6.0                    # the family the headline figures are measured on
    trials: 100                    # the max over 100 trials is near the held-out 1,000's
  - name: issue-draw               # issue 14's draw, where the shipped gains lost to PID
    overrides:
      plant.theta_draw_range: [1.0, 2.2]
      plant.coulomb_range_v: [0.2, 0.6]
  - name: heavy                    # the heavy end of ARC's box (2.5 × saturates the 10 V command at 60 mm/s)
    overrides:
      plant.theta_draw_range: [1.8, 2.2]
      plant.coulomb_range_v: [0.4, 0.6]
  - name: light                    # the light end: 0.4-0.6 × nominal, little friction
    overrides:
      plant.theta_draw_range: [0.4, 0.6]
      plant.coulomb_range_v: [0.02, 0.1]
  - name: load-change              # axis 0's θ1 × 1.5 as a step mid-move
    config: load-change.yaml
  - name: drift                    # 60 s back and forth with encoder noise and a disturbance
    config: drift.yaml
    trials: 2                      # each trial is 40 × the reference's length
    holdout_trials: 50
  - name: scurve-60mm              # a second trajectory: 60 mm S-curve in 1.2 s (peak ~100 mm/s)
    overrides:
      trajectory.profile: scurve
      trajectory.targets_mm: [60.0, 60.0, 60.0]
      trajectory.duration_s: 1.2
      observe_s: 1.8

objective:                         # per family: weighted 95 % quantile and max of the per-trial maxima
  quantile: 0.95
  tracking_quantile: 1.0
  tracking_max: 1.0
  sync_quantile: 1.0
  sync_max: 1.0
  saturation_mm: 1.0               # mm per unit share of saturated samples
  at_bound_mm: 0.1                 # mm per unit share of estimates that reached their box's bound
  relative_to: pid                 # each family's score / PID's on the same draws
  aggregate: {mean: 1.0, worst: 0.0, excess: 10.0}  # weighted mean + 10 × what any family loses to PID

holdout:
  trials: 1000                     # trials per family of the held-out check of the best point

start_points:
  - {k_v_s_mm: 0.2944, gamma_theta1: 1.136e-05, gamma_theta2: 0.007427, gamma_d: 2.467, epsilon_theta1: 17.91, epsilon_theta2: 167.9, epsilon_d: 34.1, observer_bandwidth_hz: 71.49}
