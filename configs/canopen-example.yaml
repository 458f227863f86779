# A TEMPLATE for three real CiA 402 servo drives on one CAN bus (copy it, then check every line
# marked CHECK against your drives' manuals). It is canopen-virtual.yaml with the emulator off:
# the same controller tuning for a one-period command lag at 500 Hz, which you should re-identify
# on your axes (`arcsync identify` on a trace) before trusting it.
#
# What the drives must offer: CiA 402 with cyclic synchronous torque (mode 10); SDO access to
# 0x6060/0x6061, 0x1017, 0x1006 and PDO mapping of 0x6040, 0x6071 (RPDO1) and 0x6064, 0x606C
# (TPDO1), 0x6041 (TPDO2), all synchronous (transmission type 1); EMCY. At start-up arcsync writes
# that layout over SDO, reads it all back and refuses to run if anything differs; it never enables
# a drive until you POST /api/enable.
# Units: mm, s, V (the controller's command in volts; the drives get ‰ of rated torque).
sample_period_s: 0.002        # s, controller sample period (500 Hz)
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
  # CANOPEN: 50 Hz at 500 Hz. The discrete observer's gain 2ωTs is 1.5 at 60 Hz and 500 Hz, near
  # its stability edge (2): the estimate rings at Nyquist, which the drives' one-period command
  # lag turns into an oscillation. 50 Hz keeps 2ωTs at 1.26. (Chosen with ε below by a sweep of a
  # one-period-delayed sim HAL against the undelayed one over four 30 mm moves.)
  bandwidth_hz: 50.0               # Hz, tracking observer bandwidth (kind: observer)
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
    k_v_s_mm: [0.3, 0.3, 0.3]
    gamma_theta1: [4.0e-5, 4.0e-5, 4.0e-5]
    gamma_theta2: [4.0e-4, 4.0e-4, 4.0e-4]
    gamma_d: [2.0, 2.0, 2.0]
    # ε in V·mm/s (Z·vs has those units). The paper's 0.005 is in its own unstated units; here it
    # would make h/4 ≈ 2000 V·s/mm and amplify velocity noise into saturation. These values keep
    # each term of h/4 at peak near 0.05-0.12 V·s/mm, comparable to K, so the robust term shapes
    # the error rather than the noise; steady |Z| is bounded by √(ε/K) with ε = ε1+ε2+ε3.
    # CANOPEN: ε × 16 of reference.yaml. The robust gain h/4 grows with α², and α carries the
    # velocity estimate's noise × (kp + ks); with a period of command lag in the loop the
    # reference ε made it ring (0.4 mm against 0.04 mm on the sim HAL at 500 Hz).
    epsilon_theta1: [32.0, 32.0, 32.0]
    epsilon_theta2: [1280.0, 1280.0, 1280.0]
    epsilon_d: [128.0, 128.0, 128.0]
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
  kind: canopen                    # CANOPEN: CiA 402 drives in cyclic synchronous torque mode
  canopen:
    interface: socketcan           # CHECK: python-can interface: socketcan (Linux), pcan, kvaser, ixxat, ...
    channel: can0                  # CHECK: can0 (socketcan; bring it up with `ip link set can0 up type can bitrate 1000000`), PCAN_USBBUS1 (pcan)
    bitrate_bit_s: 1000000         # CHECK: bit/s, the bus's; 500 Hz with this layout needs 1 Mbit/s (49 % load)
    node_ids: [1, 2, 3]            # CHECK: the node id set on the drive of axis 0, 1, 2
    eds_file: my-drive.eds         # CHECK: your drives' EDS, relative to this file (null: arcsync's generic one)
    units:
      counts_per_mm: 65.189864     # CHECK: counts/mm of 0x6064 (encoder counts per rev / travel per rev; gearing)
      velocity_units_per_mm_s: 1000  # CHECK: 0x606C units per mm/s (often counts/s: then = counts_per_mm)
      # CHECK: ‰ of rated torque (0x6071) per V of controller command. The controller's θ1, θ2, d are
      # in V: this sets what a volt means. Keep ±command_limit_v × this within 0x6072 (max torque).
      torque_per_mille_per_v: 200
    heartbeat_period_s: 0.05       # s, producer heartbeat written to 0x1017; a node is lost after 2 periods without one
    tpdo_deadline_fraction: 0.9    # the TPDOs must be in by this share of the period after SYNC, or the cycle is late
    late_tpdo_cycles_to_fault: 10  # late-TPDO cycles in a row that fault (each runs on the last position + velocity·Ts)
    master_node_id: 127            # node id of this master's own heartbeat (0x700 + id), which the drives watch
    master_heartbeat_ms: 20        # ms, this master's heartbeat period
    consumer_heartbeat_ms: 100     # ms, 0x1016 on each drive: no master heartbeat (or SYNC, enabled) this long and it quick-stops
    quick_stop_deceleration_mm_s2: 1000  # mm/s², 0x6085: the drives' own ramp to rest when they lose the master (0x6007 = 3)
    sdo_timeout_s: 0.3             # s, per SDO request at bring-up
    state_change_timeout_s: 0.5    # s, for enable/disable/reset to reach their CiA 402 state
    emulate: false                 # real drives (true needs interface: virtual)
sim:
  seed: 0                          # unused with real drives (the sim HAL's plant draw)
  trial: 0
  faults: []                       # timed faults are the sim HAL's; the emulated drives take them on demand
  fault_endpoint: false            # no fault injection on real drives
loop:
  controller: arc                  # pid | ac | arc, the controller in force after start-up
  settle_s: 0.6                    # s, a move's run keeps recording this long after its trajectory ends
  realtime_priority: 50            # SCHED_FIFO priority of the loop process (0: none); falls back with a warning
safety:
  soft_min_mm: [-5.0, -5.0, -5.0]      # mm, a move whose path leaves [min, max] is refused before it starts
  soft_max_mm: [105.0, 105.0, 105.0]   # mm
  following_error_at_rest_mm: [0.5, 0.5, 0.5]    # mm, following-error trip at standstill (LinuxCNC MIN_FERROR)
  following_error_at_speed_mm: [2.0, 2.0, 2.0]   # mm, trip at full speed (FERROR), linear in between
  full_speed_mm_s: [100.0, 100.0, 100.0]         # mm/s, the speed at which the full-speed limit applies
  sync_error_trip_mm: 1.0                        # mm, trip when any axis's tracking error is this far from their mean
  max_velocity_mm_s: [150.0, 150.0, 150.0]       # mm/s, moves whose peak velocity exceeds this are refused
  max_acceleration_mm_s2: [1500.0, 1500.0, 1500.0]  # mm/s², moves whose peak acceleration exceeds this are refused
  stop_deceleration_mm_s2: [500.0, 500.0, 500.0]    # mm/s², deceleration of a controlled stop (POST /api/stop)
server:
  host: 127.0.0.1                  # bind address; a non-loopback address needs ARCSYNC_TOKEN set
  port: 8000                       # TCP port of the API and the console
  data_dir: ../data                # SQLite database and the generated token (relative to this file: the repo's data/)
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
