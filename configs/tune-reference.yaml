# The tune space of the reference scenario: `arcsync tune --config configs/reference.yaml
# --space configs/tune-reference.yaml --budget 800 --trials 40 --seed 2 --workers 2`.
# ARC's gains are searched so that it stays accurate on every plant its box allows, not only on
# the reference draw: the families below are the plants and moves it is judged on, each scored
# relative to the PID baseline on the same draws (below 1: it beats PID).  The objective pushes
# the reference (its weight in the mean) and charges every family what it loses to PID (excess).
# Units as in reference.yaml: mm, s, V.
generation: 16                     # candidates asked from the optimiser at a time (never the worker count)
sampler: tpe                       # tpe (Optuna's TPE, multivariate) | random

gains:                             # every axis gets the same value; bounds inside the registry's ranges
  k_v_s_mm: {low: 0.1, high: 1.5, scale: log}           # V·s/mm (shipped 0.3)
  gamma_theta1: {low: 4.0e-6, high: 4.0e-4, scale: log} # (shipped 4e-5)
  gamma_theta2: {low: 4.0e-5, high: 2.0e-2, scale: log} # (shipped 4e-4)
  gamma_d: {low: 0.2, high: 20.0, scale: log}           # V per (mm/s · s) (shipped 2)
  epsilon_theta1: {low: 0.1, high: 40.0, scale: log}    # V·mm/s (shipped 2)
  epsilon_theta2: {low: 4.0, high: 1600.0, scale: log}  # V·mm/s (shipped 80)
  epsilon_d: {low: 0.4, high: 400.0, scale: log}        # V·mm/s (shipped 8)
  observer_bandwidth_hz: {low: 30.0, high: 120.0, scale: log}  # Hz (shipped 60; 2ωTs < 2 at 1 kHz)
  # kp_1_s, ks_1_s: not searched here: the reference keeps the paper's sliding surface (40, 35, 35 and
  # 30, 25, 25 1/s; tests/server/test_config.py holds it to them).  tune-canopen.yaml searches them.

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

# Refined from: the best points of the campaigns before (seed 1, budget 600, the objective then
# the weighted mean + the worst family; seed 3, budget 480, this objective), held out on 1,000
# trials per family; both searched kp/ks too, which are left out here.
start_points:
  - {k_v_s_mm: 0.2238, gamma_theta1: 8.577e-06, gamma_theta2: 0.003985, gamma_d: 6.924, epsilon_theta1: 8.156,
     epsilon_theta2: 63.59, epsilon_d: 113.9, observer_bandwidth_hz: 62.75}
  - {k_v_s_mm: 0.2944, gamma_theta1: 1.136e-05, gamma_theta2: 0.007427, gamma_d: 2.467, epsilon_theta1: 17.91,
     epsilon_theta2: 167.9, epsilon_d: 34.1, observer_bandwidth_hz: 71.49}
