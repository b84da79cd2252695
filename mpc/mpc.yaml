# LTV-MPC settings (payload level). Weights are continuous-time and scale-free: the input
# cost penalises the linear and angular ACCELERATION that the wrench deviation from the
# feedforward produces (R_F = r_acc / m_t^2, R_tau = r_acc M_t^-2), so one set of numbers
# fits any assembly. For a double integrator with cost q_p e^2 + q_v e'^2 + r a^2 the LQR
# gives e'' + 2 zeta w e' + w^2 e = 0 with w^2 = sqrt(q_p / r), q_v = (4 zeta^2 - 2) w^2 r:
# the values below put the position loop at w = 1.5 rad/s (the TLC's omega_3) and the
# attitude loop at w = 4.5 rad/s (the TLC's inner loop is at 4 rad/s), both with zeta = 1 and
# below the PX4 attitude loop's 6.5 rad/s, whose lag the MPC's model leaves out (as the
# paper's does). Chosen for nominal competence, measured on independent-6d (30 s, RMS
# attitude error, TLC 0.071 deg): w_att = 1.5 rad/s gave 5x the TLC's, 3.5 rad/s 1.2-1.4x,
# 4.5 rad/s 0.76x. Nothing here was tuned on the uncertainty scenarios.
period: 1/64              # s, controller update (the QP is solved every period)
dt: 1/32                  # s, prediction step
horizon: 24               # steps: 0.75 s, plus a terminal cost from the discrete Riccati equation
constraint_stages: 8      # thrust/cone limits on the first 8 stages (0.25 s): what is applied next is always
                          # constrained; the far stages only shape the plan, and 3x fewer rows halve the QP time
r_acc: 1.0                # (m/s^2)^-2 and (rad/s^2)^-2
q_pos: 5.0625             # m^-2:        w^4 r, w = 1.5 rad/s
q_vel: 4.5                # (m/s)^-2:    2 w^2 r (zeta = 1)
q_att: 410.0625           # rad^-2:       w^4 r, w = 4.5 rad/s
q_rate: 40.5              # (rad/s)^-2:   2 w^2 r
qp_solver: daqp          # the condensed QP (Riccati tail, 48 variables) by DAQP's dual active set (mpc/dense_qp.py):
                          # exact, and 2-10x faster than OSQP on the sparse QP, most under noise (benchmarks/mpc_step.py);
                          # "osqp" is the sparse QP of mpc/qp.py
daqp_screen_margin: 3.0   # N: thrust rows with less slack than this at the nominal go to DAQP, the rest are checked
                          # after the solve (and added if violated): the result is the same, only DAQP's setup shrinks.
                          # 3 N ~ 12 % of the prototype's planned T_max (24-25 N); chosen so re-solves are rare
                          # (measured in benchmarks/mpc_step.py's cases)
osqp_max_iter: 400        # the solver's iteration limit: OSQP's max_iter, or DAQP's iter_limit over one step's rounds
osqp_eps: 1.0e-4          # OSQP's eps_abs = eps_rel (not used by DAQP, whose tolerances are its defaults, 1e-6)
# Offset-free MPC (controller "mpc-of") only: a force/torque disturbance estimate from the one-step
# prediction error of the velocity and angular rate, a first-order filter per axis. Its bandwidth sits
# below the position loop's 1.5 rad/s, so the estimate is the slow part of what the model misses (mass,
# COM, steady wind), and the velocity noise it integrates stays small; chosen on hover (nominal), not on
# the uncertainty scenarios.
disturbance_bandwidth: 1.0      # rad/s
disturbance_force_max: 0.5      # x m_t g: the estimate's force is clipped per axis to half the weight
disturbance_torque_max: 0.5     # x m_t g x the farthest joint's arm: the estimate's torque, per axis
