"""Every default and limit of the simulation, in one place (the method: ``docs/method.md``).

Modules import these names; none writes the numbers again. Units are in the names.
"""
from __future__ import annotations

# --- the person (docs/method.md §1, §8): the paper's body part and the ISO/TS 15066 hand limit
HUMAN_MASS_KG = 5.6
STIFFNESS_N_M = 75_000.0  # tissue spring of the body part
PAD_STIFFNESS_N_M = 25_000.0  # the pad's own compliance, in series with the tissue
FORCE_LIMIT_N = 280.0  # hand, transient (2 x 140 N quasi-static)
QUASI_STATIC_FORCE_LIMIT_N = 140.0  # hand, quasi-static: what a clamping contact is judged against
# Largest values a parameter row may ask for: a heavier body part than a whole person, or a spring
# so stiff that a 0.5 ms physics step no longer resolves the contact, is an input error.
HUMAN_MASS_LIMIT_KG = 500.0
STIFFNESS_LIMIT_N_M = 1e6
FORCE_LIMIT_LIMIT_N = 1e4
PRESSURE_RANGE_LIMIT_N = 1e9  # above it float32 products overflow; 1e7 is the tests' "a skin that never fires"

# --- task (§2)
V_MAX_M_S = 0.5
V_MAX_LIMIT_M_S = 3.0  # the largest TCP speed a parameter row may ask for

# --- control loop (§2, §6)
CONTROL_RATE_HZ = 100.0
SUBSTEPS = 20  # physics steps of 0.5 ms per control tick; with build.TIMESTEP_S, chosen in docs/method.md §12
# phase-adaptive stepping (docs/method.md §12.1): while no body part is present a rollout steps a
# contact-free model at this many physics steps per tick (2 ms), chosen by bench/convergence.py
COARSE_SUBSTEPS = 5
STEPPINGS = ("uniform", "adaptive")
# MJX's adaptive contact pool as a share of the slots: the body part is present in 2.5-2.8 % of the
# slot-ticks, and a rollout waits in and stays in the pool up to a chunk longer (docs/method.md §12.1)
CONTACT_POOL_SHARE = 1 / 16
MAX_TIME_S = 20.0
MAX_TIME_LIMIT_S = 3600.0  # longest simulated rollout a config may ask for
POLICY_RATE_HZ = 25.0
MAX_JOINT_ACCEL_RAD_S2 = 10.0  # command rate limit, as a UR velocity interface applies
# the stop's position hold (docs/method.md §6, rollout/servo.py), 1/s: a 50 ms time constant, five
# ticks; joint stiffness kv x 20 (wrist 200 N m/rad). At 10 1/s the hand clamps of docs §6 still stall.
SERVO_KP_1_S = 20.0
RETURN_TOLERANCE_RAD = 0.05  # AVOID is back at the impact configuration
RETURN_TIMEOUT_S = 2.0
PAPER_STOP_HOLD_S = 1.0  # paper-compat STOP: stopped this long after a detection (paper §V-B, docs/method.md §6)

# --- disturbance (§3)
TRIGGER_PROGRESS = 0.5  # fraction of the phase's length at which the body part appears
TRIGGER_JITTER = 0.1  # seeded +- jitter of that fraction
STOP_OBSTACLE_LIFETIME_S = 1.0  # STOP and DECIDE runs: the body part stays at most this long
RELEASE_DELAY_S = 0.05  # the body part withdraws this long after its first contact ends
CONTACT_THRESHOLD_N = 1.0  # contact force above which a substep counts as touching
SPAWN_GAP_M = 0.002  # clearance between pad and body part when it appears
# A quasi-static contact backs the body part by a fixed support: its free body gets this mass and
# inertia. Its recoil under a 1 kN push held for 1 s is 50 um. MuJoCo reports the mass matrix as
# singular from 1e8 kg on (beside the 0.05 kg plate).
SUPPORT_MASS_KG = 1e7
SUPPORT_INERTIA_KG_M2 = 1e5
CONTACT_TYPE = "transient"

# --- skin (§4)
LEVEL_FRACTIONS = (0.05, 0.75, 0.95)  # level 0 sits 5 sigma above the default noise
NOISE_STD = 0.01
PRESSURE_RANGE_N = 80.0
PRESSURE_TAU_S = 0.01
SKIN_RATE_HZ = 30.0
# skin model "distance": the authors' simulated skin (docs/method.md §4.6, §14)
DISTANCE_SKIN_RANGE_M = 0.03  # pressure rises from this distance (pyUR compute_skin)
DISTANCE_SKIN_GAIN_1_M = 1e4  # pressure = (0.03 - d) 1e4
DISTANCE_SKIN_NOISE = 1.0  # + uniform(-1, 1) per sample (bullet_ros send_skin)
ZSCORE_LAG = 30  # samples (airskin_node.py)
ZSCORE_INFLUENCE = 0.0
ZSCORE_THRESHOLDS = (10.0, 650.0, 1000.0)  # x std, levels 0, 1, 2 (utils.py THRESHOLDS["sim"])
ZSCORE_LOCKOUT_S = 2.0  # no new touch this long after a release (utils.py)
ZSCORE_WARMUP_SEED = 0  # noise of the warm-up before the task (ours: the authors' is not recorded)

# --- joint-torque sensing, the iiwa's (§15.3): the successor paper's collision detection
JOINT_TORQUE_THRESHOLD_NM = 1.0  # a contact: some external joint torque changed by this much
JOINT_TORQUE_RATE_HZ = 30.0  # polling rate of the external torques
# the colliding link is the last joint whose torque changed by more than this (1 % of the threshold:
# in the simulation the joints after the hit link see exactly 0)
JOINT_TORQUE_CHANGE_TOL_NM = 0.01

# --- the decision reaction, DECIDE (§15.4)
DECIDE_REST_SPEED_M_S = 0.01  # a detected contact whose point moves no faster than this always stops

# --- policies (§5)
# the robot's body parts the policies know (docs/method.md §5.2): a pad's part indexes BODY_PART_LEVELS
# (the upper_arm_level, lower_arm_level and hand_level columns); every robot's pads use these names
BODY_PARTS = ("upper_arm", "lower_arm", "hand")
BODY_PART_LEVELS = (1, 0, 0)  # upper arm, lower arm, hand
UNDEFINED_SPEED_M_S = 1e-3  # below this a pad's impact direction is undefined

# --- metrics (§7)
DETECTION_PENALTY_S = 5.0

# --- deployment loop: skinjax serve / run (§13)
SERVE_RATE_HZ = 25.0  # output rate; the paper's policy rate
WATCHDOG_PERIODS = 2  # no fresh joint state for this many output periods -> every pad at level 0
SERVE_BIND_HOST = "127.0.0.1"  # loopback unless told otherwise
MAX_MESSAGE_BYTES = 4096  # a joint-state message is ~200 bytes; a larger datagram or line is refused
STAMP_RESET_S = 1.0  # a stamp this far behind the last one is a restarted clock, not a repeat
RTDE_FREQUENCY_HZ = -1.0  # ur_rtde: -1 = the controller's own rate (500 Hz on e-Series)
RTDE_RECONNECT_S = 1.0
LATENCY_WINDOW = 1_000_000  # latency statistics over the last this many replies
RUN_SPEED = 1.0  # skinjax run: simulated seconds per wall-clock second (0: as fast as possible)
RECORD_FPS = 25.0
RECORD_SIZE_PX = (480, 360)  # width, height
