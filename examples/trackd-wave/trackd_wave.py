"""A new arm primitive for trackd: wave the gripper at the door after a delivery.

Installing this distribution adds ``u_a = 5`` to the action table (9 more action classes, 54 in
all); trackd itself does not change. Policies trained before it was installed keep working:
their classes map to the running table by primitive name, and they simply never choose ``wave``.

The entry point names :data:`plugin`, the declaration: trackd reads it without running any of
the plugin's code, and imports :data:`PRIMITIVES` when it builds the action table.
"""

from trackd.api import ArmPrimitive, PluginDeclaration

WAVE = ArmPrimitive(
    name="wave",
    joints=(90, 100, 80, 90, 60, 40),
    moving_time_s=0.5,
    duration_s=1.5,
    description="raise the gripper and rock the wrist",
)

PRIMITIVES = (WAVE,)

plugin = PluginDeclaration(primitives="trackd_wave:PRIMITIVES")
