"""``trackd bringup``: a builder's first evening with their robot, step by step and safely.

``link`` holds the host's end: a :class:`~trackd.mcu.session.LinkSession` over a byte pipe (the
serial port here; the tests put the emulation rig or the simulated MCU behind it), which keeps
the session alive while the builder reads a question, and stops the motors on every way out.
``builder`` asks the person at the robot (or a script). ``sensors`` and ``motion`` are the
steps; ``results`` turns their outcomes into the TOML file ``trackd config check`` reads, and
``command`` is the CLI. docs/robot-setup.md, "Bring-up", is the builder's page.
"""
