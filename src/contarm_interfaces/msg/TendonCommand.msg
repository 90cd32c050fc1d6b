# Desired actuation of a tendon-driven arm: one value per tendon.
#
# Tendon order is section-major (s1_t1, s1_t2, s1_t3, s2_t1, ...), the order of
# the arm configuration file. `names` may be left empty to mean that order; when
# it is filled it must list every tendon once, and receivers reorder by name.
# Receivers reject (and log) a command with the wrong length, a NaN or inf value,
# an unknown mode, or a value outside the arm's limits; nothing unsafe is passed on.

# Modes
uint8 MODE_TENSION=0           # values are tendon tensions [N]
uint8 MODE_SERVO_POSITION=1    # values are AX-12 goal positions [ticks, 0..1023 over 300 deg]

# AX-12 servo position range and home (DESIGN.md: home is position 500)
float64 SERVO_POSITION_MIN=0.0     # [ticks]
float64 SERVO_POSITION_MAX=1023.0  # [ticks]
float64 SERVO_POSITION_HOME=500.0  # [ticks]

std_msgs/Header header         # stamp: when the command is meant to take effect; frame_id unused
uint8 mode                     # one of MODE_*
string[] names                 # tendon names, e.g. "s1_t1"; empty = configured order
float64[] values               # one per tendon: [N] in MODE_TENSION, [ticks] in MODE_SERVO_POSITION
