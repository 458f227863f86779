# Drift: the paper's warning that plain adaptive control (AC) lets its estimates wander out of
# their known boxes under noise and disturbance, while ARC's projection keeps them inside.
# A 60 s back-and-forth run with encoder noise and a bounded disturbance; otherwise the
# reference scenario (reference.yaml), whose comments give every unit.
sample_period_s: 0.001        # s, controller sample period (1 kHz)
observe_s: 63.5               # s, 42 moves of 1 s with 0.5 s dwells (62.5 s), then a hold
seed: 0                       # default seed of `arcsync simulate` when --seed is not given

plant:
  theta1_nominal_v_s2_mm: 0.0025   # V·s²/mm, nominal θ1 of a load-scale-1 axis (τ = θ1/θ2 = 0.05 s)
  theta2_nominal_v_s_mm: 0.05      # V·s/mm, nominal θ2 (K0 = 1/θ2 = 20 mm/s per V)
  load_scale: [1.0, 1.25, 0.8]     # -, per axis multiplier of θ1 and θ2 (the axes carry different loads)
  theta_draw_range: [0.7, 1.4]     # -, each trial's true θ1, θ2 drawn uniformly in this × nominal
  coulomb_range_v: [0.1, 0.4]      # V, each trial's Coulomb friction drawn uniformly in this range
  static_ratio: 1.4                # -, breakaway (static) friction / Coulomb friction
  stribeck_velocity_mm_s: 2.0      # mm/s, Stribeck velocity of the friction curve
  encoder_counts_per_rev: 4096     # counts/rev of the encoder (0: no quantisation)
  roller_radius_mm: 10.0           # mm, drive roller radius: 2π·10/4096 = 0.01534 mm per count
  command_limit_v: 10.0            # V, DAC range ±10 V, saturating
  dac_bits: 12                     # bits of the DAC: 20 V / 4096 = 4.88 mV steps (0: no quantisation)
  substeps: 10                     # plant sub-steps per sample where friction is not constant
  position_noise_mm: 0.01          # mm, measurement noise before quantisation (about 2/3 count)
  disturbance:
    amplitude_v: 0.3               # V, bounded external disturbance (phase-shifted sines per axis)
    frequency_hz: 2.0              # Hz
  load_changes: []                 # none in the reference; see load-change.yaml

trajectory:
  profile: cycloidal               # cycloidal | trapezoidal | scurve
  back_and_forth:
    distance_mm: 30.0              # mm, out to 30 mm and back, all axes together
    move_s: 1.0                    # s per move
    dwell_s: 0.5                   # s at rest between moves
    repeats: 21                    # out-and-back pairs: 42 moves, 62.5 s

velocity_estimator:
  # The paper's backward difference turns one encoder count into a 15 mm/s step at 1 kHz, which
  # ARC's robust term amplifies; the observer is what makes the 0.06 mm goal reachable.
  kind: observer                   # backward | filtered | observer
  cutoff_hz: 150.0                 # Hz, low-pass of the filtered difference (kind: filtered)
  bandwidth_hz: 71.49               # Hz, tracking observer bandwidth (kind: observer)
  use_reference_acceleration: true # feed the desired acceleration to the observer so it does not lag

controllers:
  sync:                            # Z = ė + kp·e + ks·es, shared by AC and ARC (the paper's values)
    kp_1_s: [40.0, 35.0, 35.0]     # 1/s, tracking error weight
    ks_1_s: [30.0, 25.0, 25.0]     # 1/s, synchronisation error weight
  pid:                             # independent PID per axis, no coupling: the baseline
    kp_v_mm: [30.0, 30.0, 30.0]    # V/mm
    ki_v_mm_s: [300.0, 300.0, 300.0]  # V/(mm·s)
    kd_v_s_mm: [0.3, 0.3, 0.3]     # V·s/mm
    ks_v_mm: [0.0, 0.0, 0.0]       # V/mm on the synchronisation error (0: independent axes)
  ac:                              # adaptive control, paper eq. (8)/(12)
    # K sets the Z loop's bandwidth K/θ1 ≈ 120 rad/s on the nominal axis: fast enough to hold
    # 0.06 mm, slow enough that the observer's residual velocity noise stays well under 1 V.
    k_v_s_mm: [0.3, 0.3, 0.3]      # V·s/mm
    # γ chosen so each estimate can cross its box in under a second of the move (a sweep over
    # γ × 0.5-2, ε × 0.5-2, K 0.3-0.5 and observer 45-80 Hz picked these):
    # |Z·α| ~ 1·200, |Z·ẋ| ~ 1·60, |Z| ~ 1 during the move.
    gamma_theta1: [4.0e-5, 4.0e-5, 4.0e-5]   # V·s²/mm per (mm/s · mm/s² · s)
    gamma_theta2: [4.0e-4, 4.0e-4, 4.0e-4]   # V·s/mm per (mm/s · mm/s · s)
    gamma_d: [2.0, 2.0, 2.0]                 # V per (mm/s · s)
  arc:                             # adaptive robust control, paper eq. (13)-(20)
    # K, γ, ε and the observer bandwidth: from the best point of `arcsync tune --space
    # configs/tune-reference.yaml --budget 480 --trials 40 --seed 3` (issue 14), with the paper's
    # kp/ks kept; held out against the old gains and PID on every family of the space
    # (README, Tuning campaigns). AC keeps its own K and γ.
    k_v_s_mm: [0.2944, 0.2944, 0.2944]
    gamma_theta1: [1.136e-05, 1.136e-05, 1.136e-05]
    gamma_theta2: [0.007427, 0.007427, 0.007427]
    gamma_d: [2.467, 2.467, 2.467]
    # ε in V·mm/s (Z·vs has those units). The paper's 0.005 is in its own unstated units; here it
    # would make h/4 ≈ 2000 V·s/mm and amplify velocity noise into saturation. These values keep
    # each term of h/4 at peak near 0.05-0.12 V·s/mm, comparable to K, so the robust term shapes
    # the error rather than the noise; steady |Z| is bounded by √(ε/K) with ε = ε1+ε2+ε3.
    # (That is the hand sweep's reasoning for its 2, 80, 8 at 1 kHz. The tuned ε below are larger:
    # a gentler robust term, leaving more to the adaptation, whose γ are larger too.)
    epsilon_theta1: [17.91, 17.91, 17.91]
    epsilon_theta2: [167.9, 167.9, 167.9]
    epsilon_d: [34.1, 34.1, 34.1]
  estimates:                       # initial estimates (the nominal plant) and the known boxes
    theta1_v_s2_mm:                # V·s²/mm, box 0.4-2.5 × nominal
      initial: [0.0025, 0.003125, 0.002]
      min: [0.001, 0.00125, 0.0008]
      max: [0.00625, 0.0078125, 0.005]
    theta2_v_s_mm:                 # V·s/mm, box 0.4-2.5 × nominal
      initial: [0.05, 0.0625, 0.04]
      min: [0.02, 0.025, 0.016]
      max: [0.125, 0.15625, 0.1]
    d_v:                           # V, friction/disturbance
      initial: [0.0, 0.0, 0.0]
      min: [-1.0, -1.0, -1.0]
      max: [1.0, 1.0, 1.0]
