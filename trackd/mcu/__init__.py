"""Everything about the MCU link of docs/protocol.md, in one folder.

The bytes: ``wire`` is the wire format, sans-IO (frames, the messages and their structs, the
sequence-numbered encoder and the counting decoder); ``cobs`` and ``crc`` are its byte stuffing
and checksum. The host's side: ``session``, sans-IO, decides the handshake, the dead-man
heartbeat, safe stops and link health. The MCU's side: ``firmware`` is what the MCU does,
sans-IO; ``sim`` serves that firmware on a pseudo-terminal, with ``faults`` injected and
``radio`` shaping the Bluetooth link, over a ``world`` (the simulator's, or a stationary one).

The real firmware in the loop (firmware/, on simavr's ATmega328P in firmware/rig/): ``rig``
spawns and steps the emulation rig, ``rig_world`` puts the simulator's world on its pins and
I2C bus, ``rig_serve`` is ``trackd sim-mcu --firmware``, ``rig_fuzz`` hurls hostile input at the
firmware's UART, and ``elfsym`` reads the firmware's counters from RAM by symbol.

The plugin that puts a real port under a session is trackd_plugins.serial_link (plugins/serial_link.py),
a thin asyncio shell; trackd.ctl.protocol is the unrelated operator control protocol.
"""
