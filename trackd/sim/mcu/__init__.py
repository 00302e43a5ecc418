"""The MCU's side of the link of docs/protocol.md, simulated or emulated: what the simulator and
the firmware's tests put at the far end of the robot's link (:mod:`trackd.mcu`).

``firmware`` is what the MCU does, sans-IO; ``sim`` serves that firmware on a pseudo-terminal,
with ``faults`` injected and ``radio`` shaping the Bluetooth link, over a ``world``
(:class:`~trackd.sim.mcu.world.WorldPort`: the simulator's, or a stationary one).

The real firmware in the loop (firmware/, on simavr's ATmega328P in firmware/rig/): ``rig``
spawns and steps the emulation rig, ``rig_world`` puts the simulator's world on its pins and
I2C bus, ``rig_mpu`` models the MPU-6050 it reads, ``rig_serve`` is ``trackd sim-mcu
--firmware``, ``rig_fuzz`` hurls hostile input at the firmware's UART, and ``elfsym`` reads the
firmware's counters from RAM by symbol.
"""
