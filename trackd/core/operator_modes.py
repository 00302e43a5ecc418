"""What the operator may put the daemon in (``trackctl mode``): the policy drives, only teleop
drives, or the robot holds still whatever the policy proposes.

The one list of them, in a module of its own so that trackctl (trackd.ctl) names them without
importing the arbiter that acts on them (trackd.core.arbiter) and what that pulls in.
"""

OPERATOR_AUTO, OPERATOR_TELEOP, OPERATOR_HOLD = "auto", "teleop", "hold"
OPERATOR_MODES = (OPERATOR_AUTO, OPERATOR_TELEOP, OPERATOR_HOLD)
