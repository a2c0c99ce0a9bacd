# Heterogeneous airframes on real PX4 firmware: a star of four PX4 SITL SIH quadrotors whose followers
# differ from the nominal airframe the controllers were designed on -- f1 0.8 kg with 30 ms motors, f2
# nominal (1 kg, 50 ms), f3 1.25 kg with 80 ms motors (SIH_MASS, SIH_T_TAU set per vehicle; swarmctl is
# not told) -- the scenario where each follower's adaptation has to absorb the difference:
#   SWARMCTL_PX4_DIR=~/PX4-Autopilot swarmctl fly --graph hetero_star_sitl.yaml
#   python bench/bench_hetero.py --backend sitl   # beside frozen gains and the PID follower (docs/results.md)
# As in the paper's lab, the drones fly on motion capture: SIH's ground truth is streamed as OptiTrack
# NatNet frames (lab-like noise and latency), the agents control on it and forward it to PX4 as
# vision, so PX4's own estimate and failsafes agree with what the agents fly on. The leader's gains
# come from SIH's own identified model (models/sih_vz.yaml, see docs/identification.md).
# Instance i = system_id - 1 has MAV_SYS_ID i+1 and sends to UDP 14540+i.
# Units are SI; NED frame (v_z > 0 is DOWN). Every key is optional unless marked required.
swarm: hetero_star_sitl      # swarm id, MQTT topic prefix swarm/<swarm>/ (required)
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
    px4_params:               # this vehicle's own PX4 parameters, merged over the swarm's
      SIH_MASS: 0.8           # SIH airframe mass [kg] (nominal 1.0)
      SIH_T_TAU: 0.03         # SIH motor time constant [s] (nominal 0.05)
  - id: f2                    # drone id [A-Za-z0-9_-] (required)
    role: follower            # leader (PID) | follower (DMRAC) (required)
    url: udpin://0.0.0.0:14542  # MAVSDK URL the agent listens on; instance 2 sends here
    system_id: 3              # MAVLink system id = instance + 1
    mocap_body: f2            # motion-capture rigid-body name
  - id: f3                    # drone id [A-Za-z0-9_-] (required)
    role: follower            # leader (PID) | follower (DMRAC) (required)
    url: udpin://0.0.0.0:14543  # MAVSDK URL the agent listens on; instance 3 sends here
    system_id: 4              # MAVLink system id = instance + 1
    mocap_body: f3            # motion-capture rigid-body name
    px4_params:               # this vehicle's own PX4 parameters, merged over the swarm's
      SIH_MASS: 1.25          # SIH airframe mass [kg] (nominal 1.0)
      SIH_T_TAU: 0.08         # SIH motor time constant [s] (nominal 0.05)

edges:                        # communication graph "from -> to": to listens to from (required)
  - leader -> f1
  - leader -> f2
  - leader -> f3

px4_params:                   # PX4 parameters every vehicle must have: set while disarmed, read back, verified
  COM_OF_LOSS_T: 0.5          # offboard setpoint timeout [s]
  COM_OBL_RC_ACT: 4           # offboard lost (agent dead): 4 = Land
  NAV_RCL_ACT: 0              # RC-loss action: disabled (no RC in this setup)
  COM_RC_IN_MODE: 4           # RC input: none at all
  COM_LOW_BAT_ACT: 3          # battery failsafe: return at critical, land at emergency
  EKF2_EV_CTRL: 15            # fuse vision: horizontal + vertical position, velocity, yaw (bits 0-3)
  EKF2_HGT_REF: 3             # height reference: vision (mocap)
  EKF2_GPS_CTRL: 0            # no GPS fusion (indoors)
  EKF2_BARO_CTRL: 0           # no barometer fusion
  EKF2_RNG_CTRL: 0            # no range-finder fusion
  EKF2_EV_NOISE_MD: 1         # vision noise from the parameters below, not from the message
  EKF2_EVP_NOISE: 0.01        # vision position noise [m]
  EKF2_EVA_NOISE: 0.05        # vision angle noise [rad]
  EKF2_EVV_NOISE: 0.05        # vision velocity noise [m/s]
  EKF2_EV_DELAY: 15           # mocap -> EKF delay [ms]
  EKF2_ACC_NOISE: 1.0         # accelerometer noise [m/s^2] (SIH's is ~1.4 per sample, default 0.35)
px4_param_policy: set         # set | verify (verify: only check, refuse to arm when one differs)

mocap:                        # motion capture: the SIH truth as OptiTrack NatNet
  source: natnet              # none | natnet
  server: 127.0.0.1           # Motive host address (in simulation the emulator binds it here)
  command_port: 1510          # NatNet command port (Motive default 1510) [1]
  multicast: false            # receive frames by multicast instead of unicast [true|false]
  up_axis: y                  # Motive streaming up axis: y (Motive default) | z
  yaw_offset_deg: 0.0         # heading of Motive +X from North towards East [deg]
  forward_rate_hz: 50         # rate of the poses sent to PX4 [Hz]
  forward_as: odometry        # vision_position (VISION_POSITION_ESTIMATE) | odometry (ODOMETRY type VISION, + velocity)
  use_for_control: true       # agents take z and v_z from mocap instead of PX4's estimate [true|false]
  vz_cutoff_hz: 10.0          # low-pass cut-off of the mocap finite-difference v_z [Hz]
  dropout_warn_s: 0.2         # pose older than this: warning [s]
  dropout_land_s: 1.0         # pose older than this: the drone lands [s]
  position_std_m: 0.005       # position std in the covariance sent to PX4 [m]
  attitude_std_rad: 0.02      # attitude std in the covariance sent to PX4 [rad]
  velocity_std_mps: 0.05      # velocity std in the ODOMETRY sent to PX4 [m/s]
  emulator:                   # the emulated Motive streaming SIH's truth
    rate_hz: 120              # frame rate [Hz]
    noise_std_m: 0.0002       # white noise on each position axis [m] (a tuned OptiTrack room: 0.1-0.3 mm)
    latency_s: 0.008          # age of every pose: camera -> client latency [s]
    seed: 7                   # noise seed [1]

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
