"""Everything about the MCU link of docs/protocol.md, in one folder.

The bytes: ``wire`` is the wire format, sans-IO (frames, the messages and their structs, the
sequence-numbered encoder and the counting decoder); ``cobs`` and ``crc`` are its byte stuffing
and checksum. The host's side: ``session``, sans-IO, decides the handshake, the dead-man
heartbeat, safe stops and link health. The MCU's side: ``firmware`` is what the MCU does,
sans-IO; ``sim`` serves that firmware on a pseudo-terminal, with ``faults`` injected and
``radio`` shaping the Bluetooth link, over a ``world`` (the simulator's, or a stationary one).

The plugin that puts a real port under a session is trackd_plugins.serial_link (plugins/serial_link.py),
a thin asyncio shell; trackd.ctl.protocol is the unrelated operator control protocol.
"""
