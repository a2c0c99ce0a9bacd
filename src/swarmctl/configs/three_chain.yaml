# The paper's Experiment 5: leader -> f1 -> f2 (f2 never hears the leader).
# Units are SI; NED frame (v_z > 0 is DOWN). Every key is optional unless marked required.
swarm: three_chain            # swarm id, MQTT topic prefix swarm/<swarm>/ (required)
backend: mock                 # mock (swarmctl's mock PX4, one per drone) | sitl (PX4 SITL, see sitl/README.md) | hardware
broker: ""                    # MQTT broker URL mqtt://host:port; "" = embedded amqtt broker in-process
loop_rate_hz: 50              # control loop rate of every agent [Hz], 1..250
tick_on: clock                # what starts a tick: clock (every period) | data (its input arriving; docs/architecture.md)

drones:                       # (required)
  - id: leader                # drone id [A-Za-z0-9_-] (required)
    role: leader              # leader (PID) | follower (DMRAC) (required)
    url: udpin://0.0.0.0:14540  # MAVSDK URL; PX4 SITL instance i sends to UDP 14540+i (required)
    system_id: 1              # MAVLink system id, unique in the swarm, 1..254 (required)
    mocap_body: leader        # motion-capture rigid-body name (default: id)
    sim:                      # mock vehicle properties (backend: mock)
      payload_kg: 0.0         # added mass the controllers are not told about [kg]
      spread: 0.0             # relative random spread of drag, thrust lag, max thrust [1]
      seed: 1                 # seed of spread and sensor noise [1]
      truth:                    # how the vehicle differs from the nominal model the controllers were designed on
        preset: nominal         # nominal (plant = identified model; hover thrust still unknown) | lab (the paper's lab, see paper_lab.yaml)
      battery_capacity_ah: 0.85  # battery capacity [A h]
      com_of_loss_t_s: 1.0    # PX4 COM_OF_LOSS_T offboard setpoint timeout [s]
  - id: f1                    # drone id [A-Za-z0-9_-] (required)
    role: follower            # leader (PID) | follower (DMRAC) (required)
    url: udpin://0.0.0.0:14541  # MAVSDK URL the agent listens on; the vehicle sends here
    system_id: 2              # MAVLink system id, unique, 1..254
    mocap_body: f1            # motion-capture rigid-body name
    sim:                      # mock vehicle properties (backend: mock)
      payload_kg: 0.0         # [kg]
      spread: 0.05            # [1]
      seed: 2                 # [1]
      truth:                    # vehicle vs nominal model
        preset: nominal         # nominal | lab
  - id: f2                    # drone id [A-Za-z0-9_-] (required)
    role: follower            # leader (PID) | follower (DMRAC) (required)
    url: udpin://0.0.0.0:14542  # MAVSDK URL the agent listens on; the vehicle sends here
    system_id: 3              # MAVLink system id, unique, 1..254
    mocap_body: f2            # motion-capture rigid-body name
    sim:                      # mock vehicle properties (backend: mock)
      payload_kg: 0.0         # [kg]
      spread: 0.05            # [1]
      seed: 3                 # [1]
      truth:                    # vehicle vs nominal model
        preset: nominal         # nominal | lab

edges:                        # communication graph "from -> to": to listens to from (required)
  - leader -> f1
  - f1 -> f2

control:                      # controller parameters
  leader:                     # leader cascade: altitude P -> v_z PID -> dF_z (also every drone's climb/hold loop)
    gains: models/paper_vz_gains.yaml  # v_z PID gains file from `swarmctl tune` (relative to this file)
    altitude_kp_1ps: 1.5      # altitude P gain [1/s]: v_z reference per metre of altitude error
    vz_limit_mps: 1.0         # largest |v_z| the altitude loop commands [m/s]
  dmrac:                      # follower DMRAC, paper eqs. 2, 6a, 8, 10, 11
    a_m: [[0.0, 1.0], [-100.0, -16.0]]  # reference model A_m on x = [v_z, a_z] (wn 10 rad/s, zeta 0.8) [[-, 1/s], [1/s^2, 1/s]]
    b_m: [0.0, 100.0]         # reference model B_m, unit DC gain [1/s^2]
    q: [[100.0, 0.0], [0.0, 1.0]]  # Lyapunov weight Q (eq. 8), symmetric positive definite [1]
    gamma: 0.05               # adaptation gain gamma of every parameter but those on a_z [1]
    gamma_az: 0.001           # adaptation gain of the parameters on a_z (a noisy derivative) [1]
    bias: true                # learn the hover-thrust offset (payload) [true|false]
    drift_guard: projection   # none (the paper) | sigma | e_mod | projection | dead_zone; projection chosen by measurement, docs/control.md
    sigma: 0.0                # sigma-modification leakage [1/s] (drift_guard: sigma)
    e_mod: 1.0                # e-modification gain [1] (drift_guard: e_mod)
    theta_max: 7.0            # projection radius, metric Gamma^-1, about the nominal gains [1] (drift_guard: projection)
    dead_zone: 0.0            # dead zone on B_m^T P e [1] (drift_guard: dead_zone)
    u_min_n: -4.0             # lower saturation of dF_z [N] (NED: negative = more thrust)
    u_max_n: 4.0              # upper saturation of dF_z [N]
    adaptation: composite     # composite (the gradient law about gains scheduled on the estimated control effectiveness) | gradient (the paper's law alone); docs/control.md
    effectiveness_memory_s: 10.0  # memory of the effectiveness estimate [s] (adaptation: composite)
    effectiveness_delay_s: 0.04   # delay of the force as the agent sees it, in the estimate's prediction [s]
    effectiveness_min: 0.3    # range of the effectiveness estimate [1]
    effectiveness_max: 3.0    # [1]
  thrust:                     # dF_z [N] -> normalized PX4 thrust
    mass_nominal_kg: 0.4614   # mass the controllers assume [kg] (identified model)
    hover_thrust: null        # normalized hover thrust [0..1]; null = read MPC_THR_HOVER at connect
    thrust_min: 0.05          # lowest normalized thrust sent in flight [0..1]
    thrust_max: 0.9           # highest normalized thrust sent [0..1]
    voltage_compensation: true  # scale thrust by (V_full/V)^2 as the battery sags [true|false]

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
  connect_timeout_s: 30.0     # time allowed to connect and become healthy [s]
  climb_timeout_s: 30.0       # still climbing this long after takeoff (not settled at the start altitude): land [s]
  sync_lost_rms_mps: 0.5      # follower's running RMS v_z error to its in-neighbour above this: sync lost (e.g. delay in the loop): land [m/s]
  sync_window_s: 3.0          # time constant of that running RMS [s]
  bus_lost_s: 5.0             # own broker connection down this long: land, the leader too (no ground command reaches it) [s]
  max_offset_m: 1.0           # farther than this horizontally from where it took off (or hold_ned_m): land [m]

network:                      # drones lost in flight (docs/architecture.md, "Time-varying networks")
  reattach: true              # a follower whose in-neighbour is lost follows its next valid candidate
  fallbacks: {}               # per follower, the drones it may follow, best first; default: upstream, then the successor
  successor: ""               # a follower that hears the leader and takes the lead when it is lost ("": nobody)
  dwell_s: 2.0                # back to a better-ranked in-neighbour once valid this long, at most once per dwell [s]
  late: {}                    # followers (leaves) that join in flight: {id: s after the go fly --distributed starts it}

security:                     # who may talk on the bus (docs/security.md)
  message_auth: true          # MAC/signature, epoch, seq, timestamp on every message; forged/replayed/stale dropped [true|false]
  secrets: ""                 # keys folder (swarmctl secure init), relative to this file; "" = ~/.swarmctl/swarms/<swarm>
  freshness_s: 3.0            # messages whose timestamp is off the receiver's clock by more are stale [s]
  tls: false                  # the secure bus: TLS + client certificates + passwords + ACL on mosquitto [true|false]

ulog:                         # each vehicle's own PX4 flight log (ULog) in the run folder (docs/real-drones.md)
  download: false             # after landing, fetch it over MAVLink into runs/<run>/px4/<drone>.ulg [true|false]
  timeout_s: 120.0            # give up the download after this long [s]
