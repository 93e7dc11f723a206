# yaml-language-server: $schema=schema/controller.schema.json
# Controller parameters of the paper, Section IV-A.
idob:
  # Pole placement of the identity DOB, eqs. (10)-(11) [1/s].
  # Joint 1 gets the first three, joint 2 the next three, joint 3 the last three.
  poles: [-40, -41, -42, -43, -44, -45, -46, -47, -48]
pfc:
  coincidence_points: 3       # n, eq. (29): step, ramp and parabola base functions
  t_ref: [1.0, 1.0, 1.0]      # target closed-loop response time per joint [s], eq. (28)
ik:
  weights: [1.0e2, 1.0e2, 1.0e1]  # W_e, eq. (20)
  damping_bias: 1.0e-8            # lambda, eq. (21)
  # q(k) of eq. (16), see docs/method.md: "estimate" = the IDOB estimate q_hat(k) (one LM
  # step from the arm's pose each cycle); "reference" = the previous set point q_ref(k-1)
  # (the IK integrates the set point, at most increment_limit rad/s).
  anchor: estimate
  offset_limit: 1.0               # anchor "estimate": max |q_tilde| per joint [rad]
  increment_limit: 3.14159265     # anchor "reference": |q_tilde| <= this * T_s [rad/s] (30 rpm)
  singular_bias: 1.0              # gain of the "+ X_e" term of eq. (19); 0 = plain Sugihara
  elbow: up                       # branch of q0_ref: up = elbow on the +y side of the base-wrist line (q2 < 0)
force:
  gain_per_newton: 10.0           # K_f = 10 * F_x^ref [1/m]
  gain_floor: 1.0                 # K_f never below this [N/m]
  lowpass_time_constant: 0.05     # load-cell low-pass [s]
  max_reference: 50.0             # largest F_x^ref accepted [N]
  # The proposed method's K_f (docs/method.md, "The adaptive force gain"): constant =
  # gain_per_newton * F_x^ref (the paper's); adaptive = the largest of that, k_p F_x^ref /
  # (k_d v_a) (approach at v_a) and k_p K_e_hat / G* (force loop damped at damping_ratio
  # for the contact stiffness estimated online), bounded and rate limited, with the
  # contact reflex (below) for the impact.
  law: adaptive
  # v_a is derived (docs/method.md, "The approach speed"): the fastest approach whose
  # impact on the stiffest contact declared here, braked by the reflex, stays below
  # impact_force; never faster than the paper's law. Declare the stiffest contact the tip
  # may meet as the tip sees it: the cell and mount in series with the arm's gears.
  max_contact_stiffness: 2.5e5    # [N/m]: a steel mount (1 MN/m) behind the harmonic drives (2.9e5 at the tip)
  impact_force: 15.0              # [N] the raw force an impact may reach (cell: 50 N, collision: 30 N)
  impact_inertia: 1.0             # the arm's inertia / J_n for the impact model (from `hpfc identify`)
  reflex:                         # the contact reflex (docs/method.md, "The contact reflex")
    threshold_sigma: 8.0          # touch at the offset + 8 sigma of the cell's noise ...
    noise_sigma: 0.01             # ... its declared noise [N] (the measured one if larger)
    threshold_min: 0.1            # ... and at least this [N]
    brake_rate: 100.0             # brake: ddq_ref -= brake_rate * dq, dq from the encoders [1/s]
    hold_time: 0.5                # full brake for [s] (the impact: no sample of K_e_hat)
    release_time: 0.2             # then the brake ramps out over [s]
    rearm_time: 0.05              # contact gone this long: armed again [s]
  # In contact, this share of each joint's friction as the IDOB measured it during the
  # approach is fed forward in the direction the loop asks for (docs/method.md, "The last
  # newtons"), faded below friction_sign_acceleration [rad/s^2]; 0 = off.
  friction_compensation: 0.8
  friction_sign_acceleration: 0.003
  damping_ratio: 0.7              # zeta of the force loop in contact
  gain_max: 1.0e6                 # K_f never above [N/m]
  contact_fraction: 0.2           # in contact at F >= this * F_x^ref (the K_e_hat fit's samples)
  min_deflection: 1.0e-5          # K_e_hat's fit believed once x_hat spreads this much (sigma) [m]
  estimate_time_constant: 0.2     # forgetting of the K_e_hat fit [s]
  rise_time_constant: 0.005       # K_f rises at most by e per this [s]
  fall_time_constant: 0.5         # K_f falls at most by e per this [s]
hpfc:                             # conventional HPFC, eqs. (41)-(44)
  pinv_rcond: 1.0e-6
  gain_sets:
    2N:
      k_phx: [30, 30, 30]
      k_dhx: [10.954451150103322, 10.954451150103322, 10.954451150103322]  # 2 sqrt(30)
      k_phf: [40, 40, 40]
    5N:
      k_phx: [30, 30, 30]
      k_dhx: [10.954451150103322, 10.954451150103322, 10.954451150103322]
      k_phf: [20, 20, 20]
drac:                             # DOB-based resolved acceleration control, eqs. (45)-(46)
  pinv_rcond: 1.0e-6
  gain_sets:
    2N:
      k_px: [15, 15, 15]
      k_dx: [7.745966692414834, 7.745966692414834, 7.745966692414834]      # 2 sqrt(15)
    5N:
      k_px: [30, 30, 30]
      k_dx: [10.954451150103322, 10.954451150103322, 10.954451150103322]   # 2 sqrt(30)
