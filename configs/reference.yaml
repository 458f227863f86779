# The reference scenario (shared/docs/reference-scenario.md): the paper's three-axis experiment
# in numbers. Every headline figure of arcsync is measured on this file. Units: mm, s, V.
sample_period_s: 0.001        # s, controller sample period (1 kHz)
observe_s: 1.6                # s, how long each trial runs (the move takes 1 s, then holds)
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
  position_noise_mm: 0.0           # mm, std of Gaussian noise added before the encoder quantises
  disturbance:
    amplitude_v: 0.0               # V, bounded external disturbance (phase-shifted sines per axis)
    frequency_hz: 0.0              # Hz
  load_changes: []                 # none in the reference; see load-change.yaml

trajectory:
  profile: cycloidal               # cycloidal | trapezoidal | scurve
  start_mm: [0.0, 0.0, 0.0]        # mm, where every axis starts
  targets_mm: [30.0, 30.0, 30.0]   # mm, 30 mm on every axis (peak 60 mm/s, 188 mm/s²)
  duration_s: 1.0                  # s

velocity_estimator:
  # The paper's backward difference turns one encoder count into a 15 mm/s step at 1 kHz, which
  # ARC's robust term amplifies; the observer is what makes the 0.06 mm goal reachable.
  kind: observer                   # backward | filtered | observer
  cutoff_hz: 150.0                 # Hz, low-pass of the filtered difference (kind: filtered)
  bandwidth_hz: 71.49               # Hz, tracking observer bandwidth (kind: observer)
  use_reference_acceleration: true # feed the desired acceleration to the observer so it does not lag

controllers:
  sync:                            # Z = ė + kp·e + ks·es, shared by AC and ARC (the paper's values)
    kp_1_s: [66.74, 66.74, 66.74]  # 1/s, tracking error weight (tuned: tune-reference.yaml, campaign 4; the paper: 40, 35, 35)
    ks_1_s: [6.663, 6.663, 6.663]  # 1/s, synchronisation error weight (tuned, as kp; the paper: 30, 25, 25)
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

# ---- The control service (arcsync serve) ----
hal:
  kind: sim                        # sim: one trial of the plant above, stepped once per period
sim:
  seed: 0                          # plant draw of the sim HAL: the same draw as `simulate --seed 0`, trial 0
  trial: 0                         # which trial of that draw
  faults: []                       # injected faults, e.g. {kind: encoder_jump, axis: 1, at_s: 2.0, jump_mm: 1.0}
  fault_endpoint: false            # true: POST /api/sim/faults exists to inject faults on demand
  command_lag_cycles: 0            # 1: commands act one period late, as a CiA 402 drive's synchronous RPDO (see canopen-virtual.yaml)
loop:
  controller: arc                  # pid | ac | arc, the controller in force after start-up
  settle_s: 0.6                    # s, a move's run keeps recording this long after its trajectory ends
  realtime_priority: 50            # SCHED_FIFO priority of the loop process (0: none); falls back with a warning
  stall_timeout_s: 0.05            # s, the API reports fault loop_stalled while the loop's heartbeat is older than this
  max_period_s: 0.1                # s, the loop trips loop_stalled when a period under control lasted longer than this
safety:
  soft_min_mm: [-5.0, -5.0, -5.0]      # mm, a move whose path leaves [min, max] is refused before it starts
  soft_max_mm: [105.0, 105.0, 105.0]   # mm
  following_error_at_rest_mm: [0.5, 0.5, 0.5]    # mm, following-error trip at standstill (LinuxCNC MIN_FERROR)
  following_error_at_speed_mm: [2.0, 2.0, 2.0]   # mm, trip at full speed (FERROR), linear in between
  full_speed_mm_s: [100.0, 100.0, 100.0]         # mm/s, the speed at which the full-speed limit applies
  sync_error_trip_mm: 1.0                        # mm, trip when any axis's tracking error is this far from their mean
  max_velocity_mm_s: [150.0, 150.0, 150.0]       # mm/s, moves whose peak velocity exceeds this are refused
  max_acceleration_mm_s2: [1500.0, 1500.0, 1500.0]  # mm/s², moves whose peak acceleration exceeds this are refused
  stop_deceleration_mm_s2: [500.0, 500.0, 500.0]    # mm/s², least deceleration of a controlled stop (a stop is never gentler than the move it ends)
  soft_limit_margin_mm: [0.5, 0.5, 0.5]          # mm, an axis measured this far beyond a soft limit trips soft_limit
  overspeed_margin_mm_s: [20.0, 20.0, 20.0]      # mm/s, an axis measured this much above max_velocity_mm_s trips overspeed
  feedforward_share: 0.9                         # -, a move's worst-plant feed-forward must stay under this share of the command limit
  nominal_margin: 1.5                            # -, the worst plant: the box's corner, θ1 and θ2 capped at this × nominal
  max_move_duration_s: 3600.0                    # s, longest move accepted
  estop_category: 1                              # 1: stop together at max_acceleration_mm_s2, then remove torque; 0: remove torque at once
  brake_timeout_s: 0.5                           # s, a controlled stop (e-stop category 1, disable) removes torque by then whatever happens
server:
  host: 127.0.0.1                  # bind address; a non-loopback address needs ARCSYNC_TOKEN set
  port: 8000                       # TCP port of the API and the console
  data_dir: ../data                # SQLite database and the generated token (relative to this file: the repo's data/)
  trusted_proxies: []              # reverse proxies (IPs or networks) whose X-Forwarded-For is believed; none: the socket's peer
  console:                         # the operator console at http://HOST:PORT/ (viser behind /viser/)
    enabled: true                  # false: REST and telemetry only, no viser server
    viser_port: 0                  # viser's own port on 127.0.0.1 (0: any free one); reach it only through /viser/
    scene_hz: 30                   # Hz, rate of 3D scene updates (viser coalesces to ~60 frames/s)
    plot_hz: 15                    # Hz, rate of live plot redraws (the estimates chart: half of it)
    plot_window_s: 5               # s, rolling window of the live plots
    plot_points: 250               # samples per plotted series (the window is decimated to this)
    stage_spacing_mm: 60           # mm, distance between the stages in the 3D view
    jog_velocity_mm_s: 10          # mm/s, initial speed of the hold-to-jog buttons
    jog_deadman_s: 0.3             # s, the axes ramp to rest this long after the last jog renewal
