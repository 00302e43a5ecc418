"""The robot's MCU link of docs/protocol.md, in one folder.

The bytes: ``wire`` is the wire format, sans-IO (frames, the messages and their structs, the
sequence-numbered encoder and the counting decoder); ``cobs`` and ``crc`` are its byte stuffing
and checksum. The host's side: ``session``, sans-IO, decides the handshake, the dead-man
heartbeat, safe stops and link health; ``port_holder`` names the process that holds a port.

The plugin that puts a real port under a session is trackd_plugins.serial_link (plugins/serial_link.py),
a thin asyncio shell; trackd.ctl.protocol is the unrelated operator control protocol. The MCU's
side, the simulated MCU and the emulation rig of the real firmware, is :mod:`trackd.sim.mcu`.
"""
