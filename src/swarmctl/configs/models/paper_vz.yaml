# Identified vertical-velocity model of the paper's leader drone (Sec. "System Identification"):
#   G_vz(s) = e^{-0.02 s} (0.319 s + 29.92) / (s^2 + 14.03 s + 3.099)
# input F_z [N] (NED, F_z = -thrust, deviation from hover), output v_z [m/s] (NED, positive down).
# Used by `swarmctl tune --model configs/models/paper_vz.yaml` (leader PID, paper eqs. 19, 20, 28).
name: paper_vz               # model name; default gains file name is <name>_gains.yaml
num: [0.319, 29.92]          # numerator b1 s + b0, highest power first: b1 [m/N], b0 [m/(N s)]
den: [1.0, 14.03, 3.099]     # denominator s^2 + a1 s + a0, highest power first: 1 [-], a1 [1/s], a0 [1/s^2]
delay_s: 0.02                # input/output delay tau_e [s] (computation + communication)
design:
  w1_rps: 10.0               # magnitude-match frequency of the order reduction, eq. 19 [rad/s]
  w2_rps: 10.0               # phase-match frequency of the order reduction, eq. 20 [rad/s]
  w_c_rps: 5.0               # desired open-loop crossover frequency w_c^d [rad/s]
  a: 0.1                     # low zero placement: tau1 = 1/(a w_c) [-]
  b: 4.0                     # high zero placement: tau2 = 1/(b w_c) [-]
  tau_f_s: 0.022             # derivative filter time constant tau_f [s]
