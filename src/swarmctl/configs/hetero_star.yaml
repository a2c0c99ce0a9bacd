# Heterogeneous airframes on the mock PX4: the star of hetero_star_sitl.yaml, its airframes on the mock's
# SIH airframe (sim.airframe: sih, the plant measured on PX4 SITL's SIH) -- f1 0.8 kg with 30 ms motors,
# f2 nominal (1 kg, 50 ms), f3 1.25 kg with 80 ms motors; the controllers designed on the nominal one and
# not told. The scenario where each follower's adaptation has to absorb the difference, without PX4:
#   swarmctl fly --graph hetero_star.yaml
#   python bench/bench_hetero.py                 # beside frozen gains and the PID follower (docs/results.md)
# Units are SI; NED frame (v_z > 0 is DOWN). Every key is optional unless marked required.
swarm: hetero_star            # swarm id, MQTT topic prefix swarm/<swarm>/ (required)
backend: mock                 # mock (swarmctl's mock PX4) | sitl (PX4 SITL, section sitl) | hardware
broker: ""                    # MQTT broker URL mqtt://host:port; "" = embedded amqtt broker in-process
loop_rate_hz: 50              # control loop rate of every agent [Hz], 1..250
tick_on: clock                # what starts a tick: clock (every period) | data (its input arriving; docs/architecture.md)

drones:                       # (required)
  - id: leader                # drone id [A-Za-z0-9_-] (required)
    role: leader              # leader (PID) | follower (DMRAC) (required)
    url: udpin://0.0.0.0:14540  # MAVSDK URL; the mock vehicle sends here (required)
    system_id: 1              # MAVLink system id, unique in the swarm, 1..254 (required)
    mocap_body: leader        # motion-capture rigid-body name (default: id)
    sim:                      # mock vehicle properties (backend: mock)
      airframe: sih           # paper (identified G_vz) | sih (PX4 SITL's SIH quadrotor)
      mass_kg: 1.0            # airframe mass [kg] (SIH nominal 1.0)
      motor_tau_s: 0.05       # thrust response time constant [s] (SIH_T_TAU nominal 0.05)
      seed: 1                 # seed of spread and sensor noise [1]
      truth:                    # how the vehicle differs from the nominal model
        preset: nominal         # nominal | lab
        vz_lag_s: 0.02          # lag of the reported v_z [s] (an estimate on motion capture)
        mpc_thr_hover: 0.5      # MPC_THR_HOVER the vehicle reports (SIH: 0.5; it truly hovers at 0.4904)
        voltage_exponent: 0.0   # SIH's thrust does not depend on its battery's voltage
      battery_capacity_ah: 5.0  # battery capacity [A h] (a 1 kg airframe)
  - id: f1                    # drone id [A-Za-z0-9_-] (required)
    role: follower            # leader (PID) | follower (DMRAC) (required)
    url: udpin://0.0.0.0:14541  # MAVSDK URL the agent listens on; its vehicle sends here
    system_id: 2              # MAVLink system id, unique in the swarm, 1..254
    mocap_body: f1            # motion-capture rigid-body name
    sim:                      # mock vehicle properties (backend: mock)
      airframe: sih           # paper (identified G_vz) | sih (PX4 SITL's SIH quadrotor)
      mass_kg: 0.8            # airframe mass [kg] (SIH nominal 1.0)
      motor_tau_s: 0.03       # thrust response time constant [s] (SIH_T_TAU nominal 0.05)
      seed: 2                 # seed of spread and sensor noise [1]
      truth:                    # how the vehicle differs from the nominal model
        preset: nominal         # nominal | lab
        vz_lag_s: 0.02          # lag of the reported v_z [s] (an estimate on motion capture)
        mpc_thr_hover: 0.5      # MPC_THR_HOVER the vehicle reports (SIH: 0.5; it truly hovers at 0.4904)
        voltage_exponent: 0.0   # SIH's thrust does not depend on its battery's voltage
      battery_capacity_ah: 5.0  # battery capacity [A h] (a 1 kg airframe)
  - id: f2                    # drone id [A-Za-z0-9_-] (required)
    role: follower            # leader (PID) | follower (DMRAC) (required)
    url: udpin://0.0.0.0:14542  # MAVSDK URL the agent listens on; its vehicle sends here
    system_id: 3              # MAVLink system id, unique in the swarm, 1..254
    mocap_body: f2            # motion-capture rigid-body name
    sim:                      # mock vehicle properties (backend: mock)
      airframe: sih           # paper (identified G_vz) | sih (PX4 SITL's SIH quadrotor)
      mass_kg: 1.0            # airframe mass [kg] (SIH nominal 1.0)
      motor_tau_s: 0.05       # thrust response time constant [s] (SIH_T_TAU nominal 0.05)
      seed: 3                 # seed of spread and sensor noise [1]
      truth:                    # how the vehicle differs from the nominal model
        preset: nominal         # nominal | lab
        vz_lag_s: 0.02          # lag of the reported v_z [s] (an estimate on motion capture)
        mpc_thr_hover: 0.5      # MPC_THR_HOVER the vehicle reports (SIH: 0.5; it truly hovers at 0.4904)
        voltage_exponent: 0.0   # SIH's thrust does not depend on its battery's voltage
      battery_capacity_ah: 5.0  # battery capacity [A h] (a 1 kg airframe)
  - id: f3                    # drone id [A-Za-z0-9_-] (required)
    role: follower            # leader (PID) | follower (DMRAC) (required)
    url: udpin://0.0.0.0:14543  # MAVSDK URL the agent listens on; its vehicle sends here
    system_id: 4              # MAVLink system id, unique in the swarm, 1..254
    mocap_body: f3            # motion-capture rigid-body name
    sim:                      # mock vehicle properties (backend: mock)
      airframe: sih           # paper (identified G_vz) | sih (PX4 SITL's SIH quadrotor)
      mass_kg: 1.25           # airframe mass [kg] (SIH nominal 1.0)
      motor_tau_s: 0.08       # thrust response time constant [s] (SIH_T_TAU nominal 0.05)
      seed: 4                 # seed of spread and sensor noise [1]
      truth:                    # how the vehicle differs from the nominal model
        preset: nominal         # nominal | lab
        vz_lag_s: 0.02          # lag of the reported v_z [s] (an estimate on motion capture)
        mpc_thr_hover: 0.5      # MPC_THR_HOVER the vehicle reports (SIH: 0.5; it truly hovers at 0.4904)
        voltage_exponent: 0.0   # SIH's thrust does not depend on its battery's voltage
      battery_capacity_ah: 5.0  # battery capacity [A h] (a 1 kg airframe)

edges:                        # communication graph "from -> to": to listens to from (required)
  - leader -> f1
  - leader -> f2
  - leader -> f3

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
