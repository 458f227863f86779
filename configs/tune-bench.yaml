# The small space `arcsync bench tune --space configs/tune-bench.yaml --budget 200 --trials 20` times:
# four gains, three families, so that 2 × 200 evaluations take minutes, not the full space's hour.
generation: 16
gains:
  k_v_s_mm: {low: 0.1, high: 1.5, scale: log}
  gamma_d: {low: 0.2, high: 20.0, scale: log}
  epsilon_d: {low: 0.4, high: 400.0, scale: log}
  observer_bandwidth_hz: {low: 30.0, high: 120.0, scale: log}
families:
  - name: reference
  - name: heavy
    overrides: {plant.theta_draw_range: [1.8, 2.2], plant.coulomb_range_v: [0.4, 0.6]}
  - name: light
    overrides: {plant.theta_draw_range: [0.4, 0.6], plant.coulomb_range_v: [0.02, 0.1]}
