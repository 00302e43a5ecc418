"""The built-in plugins' declarations: what each offers, read without importing its code.

Each entry point of trackd's own ``[project.entry-points.trackd]`` names one of these, exactly as
a third-party distribution names its own (docs/plugins.md). A plugin's module is imported when a
config picks one of its implementations: the robot's daemon imports the serial link, its
mission, policies, teleop source and sinks, and no simulator. This module imports nothing else.
"""

from __future__ import annotations

from trackd.plugin_declaration import Implementation, PluginDeclaration

primitives = PluginDeclaration(primitives="trackd.model.actions:DEFAULT_PRIMITIVES")

idle = PluginDeclaration(
    Implementation("policy", "idle", "trackd_plugins.idle:make_idle",
                   description="always the idle action: arm middle, stopped"),
)

serial = PluginDeclaration(
    Implementation("transport", "serial", "trackd_plugins.serial_link:make_serial_link",
                   options="trackd_plugins.serial_link:SerialOptions",
                   description="MCU over a serial device (HC-05 Bluetooth: /dev/rfcomm0), docs/protocol.md"),
)

sim = PluginDeclaration(
    Implementation("transport", "sim", "trackd_plugins.sim_link:make_sim_link",
                   options="trackd_plugins.sim_link:SimLinkOptions",
                   description="the simulator behind a simulated MCU on a pseudo-terminal (docs/protocol.md)"),
)

delivery = PluginDeclaration(
    Implementation("mission", "delivery", "trackd_plugins.delivery:make_delivery",
                   options="trackd_plugins.delivery:DeliveryOptions",
                   description="the paper's FSM: mobility until facing the wall, then manipulation on a timer"),
    Implementation("mission", "mobility-only", "trackd_plugins.delivery:make_mobility_only",
                   description="always the mobility policy"),
)

lstm = PluginDeclaration(
    Implementation("policy", "lstm", "trackd_plugins.lstm_policy:make_lstm",
                   options="trackd_plugins.lstm_policy:LstmOptions", check="trackd_plugins.lstm_policy:check_lstm",
                   description="exported LSTM policy file, exact sliding-window inference (numpy)"),
)

expert = PluginDeclaration(
    Implementation("teleop", "expert", "trackd_plugins.expert:make_teleop",
                   options="trackd.sim.expert:ExpertOptions",
                   description="scripted expert with ground truth and human reaction times (simulator only)"),
    Implementation("policy", "expert", "trackd_plugins.expert:make_policy",
                   options="trackd.sim.expert:ExpertOptions",
                   description="the scripted expert as a policy, for lockstep evaluation (simulator only)"),
)

demonstrator = PluginDeclaration(
    Implementation("teleop", "demonstrator", "trackd.sim.demonstrator:make_teleop",
                   options="trackd.sim.demonstrator:DemonstratorOptions",
                   description="simulated operator driving on what the robot senses, idle between manoeuvres, "
                               "marking its mistakes (simulator only)"),
)

msgpack_log = PluginDeclaration(
    Implementation("sink", "msgpack", "trackd_plugins.msgpack_log:make_msgpack_sink",
                   options="trackd_plugins.msgpack_log:MsgpackLogOptions",
                   description="framed msgpack log files with CRCs; fsync every second, rotation by size and age"),
)

ps4 = PluginDeclaration(
    Implementation("teleop", "ps4", "trackd_plugins.ps4:make_ps4", options="trackd_plugins.ps4:Ps4Options",
                   description="a PS4 pad through evdev: L1 dead-man, left stick drives, Share/Options mark a span"),
)

keyboard = PluginDeclaration(
    Implementation("teleop", "keyboard", "trackd_plugins.keyboard:make_keyboard",
                   options="trackd_plugins.keyboard:KeyboardOptions",
                   description="drive from the terminal: Enter engages, qwe/asd/zsc (layout: qwerty, azerty, qwertz), "
                               "? shows the keys"),
)

i2c_imu = PluginDeclaration(
    Implementation("sensor", "i2c-imu", "trackd_plugins.i2c_imu:make_i2c_imu", provides=("imu",),
                   options="trackd_plugins.i2c_imu:I2cImuOptions", check="trackd_plugins.i2c_imu:check_i2c_imu",
                   description="MPU-6050 on the companion computer's I2C bus, complementary filter (needs trackd[i2c])"),
)

web = PluginDeclaration(
    Implementation("sink", "web", "trackd_plugins.web:make_web_view", options="trackd.web.options:WebOptions",
                   check="trackd_plugins.web:check_web_view",
                   description="a live view in the browser on 127.0.0.1:8080 (plots, pose, e-stop); docs/webview.md"),
)

foxglove = PluginDeclaration(
    Implementation("sink", "foxglove", "trackd_plugins.foxglove_sink:make_foxglove_sink",
                   options="trackd_plugins.foxglove_sink:FoxgloveOptions",
                   check="trackd_plugins.foxglove_sink:check_foxglove_sink",
                   description="live channels for Foxglove on ws://127.0.0.1:8765, as the MCAP export's; "
                               "docs/webview.md"),
)
