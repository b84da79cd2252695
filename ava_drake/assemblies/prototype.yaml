# The paper's prototype (Shi, Wang, Yu, Drones 2022, 6(10):272, Section 4 and Table 1):
# three F450-class quadrotors in a star on passive ball joints.
# Every value is the paper's or says where it comes from ("assumed" = a plausible
# value for this class of vehicle, not measured on the prototype).
name: prototype
description: Three F450 quadrotors in a star (the paper's prototype, Table 1)
gravity: 9.81                       # m/s^2

payload:
  # Table 1: whole AVA 6.24 kg minus 3 x 1.58 kg sub-aircraft = 1.50 kg (platform, connectors, avionics).
  mass: 1.50                        # kg
  # Assumed: carbon star frame of 1.5 kg reaching the joints at 0.45 m, roughly a thin
  # disc of radius 0.45 m with the avionics at the centre (m r^2/4, m r^2/2, rounded).
  inertia: [0.076, 0.076, 0.152]    # kg m^2, principal moments about the payload COM, payload frame
  # The landing gear (ava_drake.systems.ground): point feet on penalty springs, used when a scenario sets
  # envelope.ground_contact. Assumed throughout (the paper shows and rates no gear):
  landing_gear:
    # Three feet 0.15 m below the payload COM (the origin of F2; the joints sit in its plane, so the AVA COM
    # is at the same height) at r = 0.25 m, 60 deg off the arms (between the quadrotors, inside their rotor
    # discs' shadow): the COM's 0.15 m above a 0.25 m-radius triangle tips only past about 40 deg.
    feet:                           # m, payload frame F2, from the payload COM
      - [0.125, 0.216506, -0.15]
      - [-0.25, 0.0, -0.15]
      - [0.125, -0.216506, -0.15]
    # Carbon/plastic legs of this class deflect millimetres: at rest each foot holds m_t g / 3 = 20.4 N, so
    # 10 kN/m sinks 2.0 mm. Vertical mode sqrt(3 k / m_t) = 69 rad/s (11 Hz): 0.135 rad per 1/512 s RK3 step,
    # well inside its stability region, so contact costs no smaller steps.
    stiffness: 10000.0              # N/m, per foot
    # zeta = 3 c / (2 sqrt(3 k m_t)) = 0.69 for the vertical mode: a touchdown bounces little.
    damping: 200.0                  # N s/m, per foot
    friction: 0.5                   # Coulomb coefficient, rubber foot on concrete or grass (assumed, 0.4-0.8)
    # Below this sliding speed friction grows linearly (regularised Coulomb): at rest its slope
    # mu m_t g / v / m_t = 98 /s is 0.19 per RK3 step; the slip creep under a 1 N side force is
    # 1 N x 0.05 m/s / (0.5 x 61 N) = 1.6 mm/s.
    slip_speed: 0.05                # m/s

sub_aircraft_defaults:
  mass: 1.58                        # kg, Table 1
  # Assumed: F450-class 1.6 kg quadrotor (0.225 m arms); same order as published F450
  # identifications (Ixx, Iyy ~ 0.015-0.02, Izz ~ 0.03 kg m^2).
  inertia: [0.017, 0.017, 0.030]    # kg m^2, about its COM, body FLU
  # Assumed: 4 motors of about 10 N each (2212-class motor, 10-inch prop, 4S). Table 1's
  # 1.50 kg payload capacity per quadrotor means about 30 N at hover with full load.
  thrust_max: 40.0                  # N, the four motors at full thrust (4 x 10 N)
  thrust_min: 1.0                   # N, the four at idle (PX4 keeps motors spinning when armed), assumed
  # Motors and PX4's mixer (ava_drake.mixer): a quad-X with PX4's rotor order. Torque is what the motors make:
  # a normalised roll/pitch torque of 1 (unsaturated) is 2 x 10 N x 0.225 m = 4.5 N m, yaw 4 x 10 N x 0.016 m
  # = 0.64 N m; with airmode off full roll torque exists only near half collective (DESIGN.md section 5).
  arm_length: 0.225                 # m, centre to rotor (F450: 450 mm diagonal)
  # PX4's x500 Gazebo model (PX4/PX4-gazebo-models, models/x500/model.sdf): momentConstant 0.016 m and the
  # rotor speed's time constants 0.0125 s up, 0.025 s down (its MulticopterMotorModel) - the same class of vehicle.
  yaw_moment_coefficient: 0.016     # m, yaw moment per newton of thrust (CA_ROTORn_KM)
  motor_time_constant_up: 0.0125    # s, rotor speed lag while speeding up
  motor_time_constant_down: 0.025   # s, rotor speed lag while slowing down
  # Assumed: the ESC/prop's thrust curve, rel_thrust = f x^2 + (1 - f) x, with PX4's THR_MDL_FAC tuned to it
  # (attitude_controller.thr_mdl_fac), as PX4's tuning guide asks.
  motor_thrust_curve: 0.3
  # The payload allocators plan thrusts that leave PX4 20 % of its full roll/pitch torque at either end
  # (airmode off): [thrust_max x (idle/full + 0.2/sqrt 2), thrust_max x (1 - 0.2/sqrt 2)] = [6.66, 34.34] N.
  torque_reserve: 0.2
  cone_half_angle_deg: 55.0         # deg, Section 4.1: ball-joint range phi = 55 deg
  heading_deg: 0.0                  # deg, quadrotor yaw relative to the payload's (Remark 4, see allocator)
  # The ball joint's stop (DESIGN.md section 8): a one-sided spring-damper couple past the cone.
  # Chosen, not measured (the paper gives no joint data): stiff enough that impacts stay within 1 deg
  # of the cone in every built-in scenario (measured with 400 N m/rad: up to 1.26 deg on sub-failure;
  # 1000: 0.73 deg; 2000: 0.50 deg) and holds PX4's full roll torque (4.5 N m) at 0.13 deg past it;
  # natural frequency sqrt(k / J_xx) = 343 rad/s, 0.67 rad per 1/512 s step, inside RK3's stability
  # region (|z| < 1.73 on the imaginary axis). Damped at zeta = 0.7 on the roll inertia:
  # c = 2 zeta sqrt(k J_xx) = 8.16.
  joint_stop_stiffness: 2000.0      # N m/rad
  joint_stop_damping: 8.16          # N m s/rad

sub_aircraft:
  # Joint centres (= quadrotor COMs) 120 deg apart at r = 0.45 m in the platform plane.
  # Assumed radius: F450 rotor tips reach 0.225 m + 0.127 m (10-inch prop) = 0.35 m from
  # each quadrotor's centre; adjacent centres are r*sqrt(3) = 0.78 m apart > 2 * 0.35 m.
  - {name: sub1, node_id: 1, position: [0.45, 0.0, 0.0]}         # m, payload frame F2
  - {name: sub2, node_id: 2, position: [-0.225, 0.389711, 0.0]}  # m
  - {name: sub3, node_id: 3, position: [-0.225, -0.389711, 0.0]} # m

attitude_controller:
  # PX4 mc_att_control / mc_rate_control defaults (DESIGN.md section 5).
  rate_period: 1/512                # s, rate loop (PX4 runs it per gyro sample, 400 Hz; 512 Hz is exact in binary)
  attitude_period: 1/256            # s, attitude loop (PX4: per attitude estimate, ~250 Hz)
  attitude_p: [6.5, 6.5, 2.8]       # 1/s, MC_ROLL_P, MC_PITCH_P, MC_YAW_P
  yaw_weight: 0.4                   # MC_YAW_WEIGHT
  rate_limit_deg_s: [220.0, 220.0, 200.0]  # deg/s, MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, MC_YAWRATE_MAX
  rate_p: [0.15, 0.15, 0.2]         # normalised torque per rad/s, MC_*RATE_P
  rate_i: [0.2, 0.2, 0.1]           # normalised torque per rad, MC_*RATE_I
  rate_d: [0.003, 0.003, 0.0]       # normalised torque per rad/s^2, MC_*RATE_D
  rate_ff: [0.0, 0.0, 0.0]          # normalised torque per rad/s, MC_*RATE_FF
  integrator_limit: [0.3, 0.3, 0.3] # normalised torque, MC_RR_INT_LIM etc.
  # PX4 v1.14 defaults: 2nd-order Butterworth filters, run here at the rate loop's 512 Hz (PX4 filters at the
  # raw gyro rate). The command computed from a gyro sample reaches the motors one rate period later (1/512 s).
  gyro_cutoff_hz: 40.0              # Hz, IMU_GYRO_CUTOFF (40 Hz since v1.14; 30 Hz before)
  dterm_cutoff_hz: 30.0             # Hz, IMU_DGYRO_CUTOFF
  thr_mdl_fac: 0.3                  # THR_MDL_FAC (PX4 default 0; set to the motors' curve above)
  airmode: disabled                 # MC_AIRMODE: disabled (PX4 default), roll_pitch, roll_pitch_yaw

tlc:
  # Payload controller, PD-spectral gains (DESIGN.md section 4). The payload pushes through
  # the quadrotors' thrust directions, which follow their commands at the PX4 attitude
  # loop's ~6.5 rad/s, so the payload loops sit well below it (see README, "Gains").
  period: 1/128                     # s, controller rate (~ the paper's ROS controller on the Jetson)
  omega_att_outer: 1.2              # rad/s, omega_1: K_P1 = 2 zeta_1 omega_1, K_I1 = omega_1^2
  zeta_att_outer: 1.0               # zeta_1
  omega_att_inner: 4.0              # rad/s, omega_2: K_2 = M_t omega_2
  omega_pos: 1.5                    # rad/s, omega_3: K_4 = omega_3^2
  zeta_pos: 1.0                     # zeta_3: K_3 = 2 zeta_3 omega_3
  omega_pos_integral: 0.5           # rad/s, integral pole on e_p (0 disables)
  # Integral limits sized from the steady loads they must hold (both integrals stop growing while w_0d is clipped
  # or the allocator saturates, see TlcController). Attitude: a COM 5 cm from where the controller believes it
  # loads the platform with m_t g x 0.05 = 3.06 N m; held when K_2 w_0d = M_t omega_2 K_I1 int e_R = 3.06 N m,
  # int e_R = 3.06 / (0.556 x 4.0 x 1.44) = 0.96 rad s about roll/pitch (M_t,xx = 0.556 kg m^2).
  attitude_integral_limit: 1.0      # rad s, per axis
  # Position: the paper's flights carried an extra 2.5 kg the controller does not model: 2.5 x 9.81 / 6.24 =
  # 3.93 m/s^2 for K_i int e_p, K_i = omega_i omega_3^2 = 0.5 x 1.5^2 = 1.125 /s^3; with 25 % headroom
  # K_i x 4.4 = 4.95 m/s^2.
  position_integral_limit: 4.4      # m s, per axis
  angular_rate_limit: 1.5           # rad/s, per axis, on omega_0d
