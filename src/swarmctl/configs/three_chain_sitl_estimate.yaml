# Experiment 5 on PX4 SITL (SIH) WITHOUT motion capture: the agents fly on PX4's own estimate, with
# the estimator set up for SIH's sensors (range finder as height reference, matched accelerometer
# noise) instead of PX4's defaults, whose v_z bias sank the leader. Compare with three_chain_sitl.yaml
# (mocap truth): docs/results.md. Needs sitl.px4_dir or $SWARMCTL_PX4_DIR (sitl/README.md).
# Instance i = system_id - 1 has MAV_SYS_ID i+1 and sends to UDP 14540+i.
# Units are SI; NED frame (v_z > 0 is DOWN). Every key is optional unless marked required.
swarm: three_chain_sitl_est   # swarm id, MQTT topic prefix swarm/<swarm>/ (required)
backend: sitl                 # mock (swarmctl's mock PX4) | sitl (PX4 SITL, section sitl) | hardware
broker: ""                    # MQTT broker URL mqtt://host:port; "" = embedded amqtt broker in-process
loop_rate_hz: 50              # control loop rate of every agent [Hz], 1..250
tick_on: clock                # what starts a tick: clock (every period) | data (its input arriving; docs/architecture.md)

sitl:                         # PX4 SITL instances (backend: sitl)
  start: true                 # swarmctl starts one instance per drone and stops them after the flight
  px4_dir: ""                 # PX4-Autopilot checkout with build/px4_sitl_default; "" = $SWARMCTL_PX4_DIR
  model: sihsim_quadx         # PX4_SIM_MODEL: the SIH quadrotor
  speed_factor: 1.0           # PX4_SIM_SPEED_FACTOR (1 = real time) [1]
  truth_rate_hz: 100          # ground truth HIL_STATE_QUATERNION rate asked from each instance [Hz]
  boot_timeout_s: 30          # time for every instance to boot and stream its truth [s]

drones:                       # (required)
  - id: leader                # drone id [A-Za-z0-9_-] (required)
    role: leader              # leader (PID) | follower (DMRAC) (required)
    url: udpin://0.0.0.0:14540  # MAVSDK URL; SITL instance i sends to UDP 14540+i (required)
    system_id: 1              # MAVLink system id = SITL instance + 1, 1..10 (required)
    mocap_body: leader        # motion-capture rigid-body name (default: id)
  - id: f1                    # drone id [A-Za-z0-9_-] (required)
    role: follower            # leader (PID) | follower (DMRAC) (required)
    url: udpin://0.0.0.0:14541  # MAVSDK URL the agent listens on; instance 1 sends here
    system_id: 2              # MAVLink system id = instance + 1
    mocap_body: f1            # motion-capture rigid-body name
  - id: f2                    # drone id [A-Za-z0-9_-] (required)
    role: follower            # leader (PID) | follower (DMRAC) (required)
    url: udpin://0.0.0.0:14542  # MAVSDK URL the agent listens on; instance 2 sends here
    system_id: 3              # MAVLink system id = instance + 1
    mocap_body: f2            # motion-capture rigid-body name

edges:                        # communication graph "from -> to": to listens to from (required)
  - leader -> f1
  - f1 -> f2

px4_params:                   # PX4 parameters every vehicle must have: set while disarmed, read back, verified
  COM_OF_LOSS_T: 0.5          # offboard setpoint timeout [s]
  COM_OBL_RC_ACT: 4           # offboard lost (agent dead): 4 = Land
  NAV_RCL_ACT: 0              # RC-loss action: disabled (no RC in this setup)
  COM_RC_IN_MODE: 4           # RC input: none at all
  COM_LOW_BAT_ACT: 3          # battery failsafe: return at critical, land at emergency
  EKF2_HGT_REF: 2             # height reference: range finder (SIH's is noise-free at 50 Hz)
  EKF2_RNG_CTRL: 2            # range finder fusion: always on
  EKF2_RNG_NOISE: 0.01        # range finder noise [m]
  EKF2_RNG_SFE: 0.0           # range finder noise scaling with distance [m/m]
  EKF2_BARO_NOISE: 0.1        # barometer noise [m] (SIH's ~0.08 m; default 3.5)
  EKF2_GPS_CTRL: 5            # GPS fusion: horizontal position + velocity, no GPS height
  EKF2_ACC_NOISE: 1.0         # accelerometer noise [m/s^2] (SIH's is ~1.4 per sample, default 0.35)
px4_param_policy: set         # set | verify (verify: only check, refuse to arm when one differs)

control:                      # controller parameters
  leader:                     # leader cascade: altitude P -> v_z PID -> dF_z (also every drone's climb/hold loop)
    gains: models/sih_vz_gains.yaml  # v_z PID gains from `swarmctl tune --model models/sih_vz.yaml`
    altitude_kp_1ps: 1.5      # altitude P gain [1/s]: v_z reference per metre of altitude error
    vz_limit_mps: 1.0         # largest |v_z| the altitude loop commands [m/s]
  dmrac:                      # follower DMRAC, paper eqs. 2, 6a, 8, 10, 11
    a_m: [[0.0, 1.0], [-125.4, -24.2]]  # reference model A_m on x = [v_z, a_z]: the SIH leader closed loop (wn 11.2 rad/s, zeta 1.08, `swarmctl tune`) [[-, 1/s], [1/s^2, 1/s]]
    b_m: [0.0, 125.4]         # reference model B_m, unit DC gain [1/s^2]
    q: [[125.4, 0.0], [0.0, 1.0]]  # Lyapunov weight Q = diag(wn^2, 1) (eq. 8), symmetric positive definite [1]
    gamma: 0.05               # adaptation gain gamma of every parameter but those on a_z [1]
    gamma_az: 0.001           # adaptation gain of the parameters on a_z (a noisy derivative) [1]
    bias: true                # learn the hover-thrust offset [true|false]
    drift_guard: projection   # none (the paper) | sigma | e_mod | projection | dead_zone; projection chosen by measurement, docs/control.md
    sigma: 0.0                # sigma-modification leakage [1/s] (drift_guard: sigma)
    e_mod: 1.0                # e-modification gain [1] (drift_guard: e_mod)
    theta_max: 7.0            # projection radius, metric Gamma^-1, about the nominal gains [1] (drift_guard: projection)
    dead_zone: 0.0            # dead zone on B_m^T P e [1] (drift_guard: dead_zone)
    u_min_n: -8.0             # lower saturation of dF_z [N] (NED: negative = more thrust); SIH's 1 kg: the thrust range binds (-7.8 N), not this (+-4 N left a 1.25 kg follower 1.6 N to climb with)
    u_max_n: 8.0              # upper saturation of dF_z [N]
    nominal_model: models/sih_vz.yaml  # airframe the followers' initial gains are matched to
    adaptation: composite     # composite (the gradient law about gains scheduled on the estimated control effectiveness) | gradient (the paper's law alone); docs/control.md
    effectiveness_memory_s: 10.0  # memory of the effectiveness estimate [s] (adaptation: composite)
    effectiveness_delay_s: 0.04   # delay of the force as the agent sees it, in the estimate's prediction [s]
    effectiveness_min: 0.3    # range of the effectiveness estimate [1]
    effectiveness_max: 3.0    # [1]
  thrust:                     # dF_z [N] -> normalized PX4 thrust
    mass_nominal_kg: 1.0      # mass the controllers assume [kg]: SIH_MASS of PX4's SIH quadrotor
    hover_thrust: null        # normalized hover thrust [0..1]; null = read MPC_THR_HOVER at connect
    thrust_min: 0.05          # lowest normalized thrust sent in flight [0..1]
    thrust_max: 0.9           # highest normalized thrust sent [0..1]
    voltage_compensation: false  # SIH's thrust does not depend on its simulated battery [true|false]
  position:                   # horizontal position hold through roll/pitch while the vertical laws fly
    enabled: true             # hold north/east at the take-off point [true|false]
    kp_1ps2: 4.0              # acceleration per metre of position error [1/s^2]
    kd_1ps: 3.6               # acceleration per m/s of velocity [1/s]
    ki_1ps3: 2.5              # acceleration per metre-second of integrated error [1/s^3]
    max_tilt_deg: 8.0         # largest roll/pitch commanded [deg]

profile:                      # reference profile on v_z
  kind: square                # square | steps | prbs
  amplitude_mps: 0.3          # square-wave amplitude on v_z [m/s]
  period_s: 4.0               # square-wave period [s]
  duration_s: 24.0            # profile length [s]
  start_altitude_m: 1.5       # altitude above home where the profile starts [m]

failsafe:                     # failsafe thresholds
  neighbour_stale_s: 0.5      # in-neighbour message older than this: follower holds its altitude [s]
  neighbour_age: sent         # that age: "sent" = since its sender stamped it, or received if later (clocks must agree); "received"
  neighbour_lost_s: 10.0      # stale this long: the follower lands [s]
  telemetry_timeout_s: 1.0    # own telemetry older than this: land [s]
  min_altitude_m: 0.3         # altitude envelope during the profile [m]
  max_altitude_m: 10.0        # [m]
  max_abs_vz_mps: 3.0         # |v_z| above this is a tracking failure: land [m/s]
  battery_land_remaining: 0.10  # land below this remaining charge [0..1]
  connect_timeout_s: 60.0     # time allowed to connect, become healthy and arm [s] (SITL: ~5-10 s to ready)
  climb_timeout_s: 30.0       # still climbing this long after takeoff (not settled at the start altitude): land [s]
  sync_lost_rms_mps: 0.5      # follower's running RMS v_z error to its in-neighbour above this: sync lost (e.g. delay in the loop): land [m/s]
  sync_window_s: 3.0          # time constant of that running RMS [s]
