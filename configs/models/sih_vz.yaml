# PROVISIONAL (to be replaced by the identified model): PX4 SITL SIH quadrotor, vertical velocity,
# from its parameters (SIH_MASS 1 kg, 4 SIH_T_MAX = 20 N, SIH_KDV drag 1/s, SIH_T_TAU 50 ms, ~40 ms delay).
name: sih_vz                 # model name; default gains file name is <name>_gains.yaml
num: [20.0]                  # numerator, highest power first [m/(N s^3)]
den: [1.0, 21.0, 20.0]       # denominator s^2 + a1 s + a0 [-, 1/s, 1/s^2]
delay_s: 0.04                # input/output delay [s]
design:
  w1_rps: 10.0               # magnitude-match frequency of the order reduction, eq. 19 [rad/s]
  w2_rps: 10.0               # phase-match frequency of the order reduction, eq. 20 [rad/s]
  w_c_rps: 5.0               # desired open-loop crossover frequency w_c^d [rad/s]
  a: 0.1                     # low zero placement: tau1 = 1/(a w_c) [-]
  b: 4.0                     # high zero placement: tau2 = 1/(b w_c) [-]
  tau_f_s: 0.022             # derivative filter time constant tau_f [s]
