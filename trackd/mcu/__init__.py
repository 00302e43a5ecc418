"""Both ends of the MCU link of docs/protocol.md, apart from the bytes themselves (trackd.protocol).

``session``: the host's side, sans-IO (the serial transport drives it). ``firmware``: what the
MCU does, sans-IO; ``sim``: that firmware served on a pseudo-terminal, with ``faults`` injected,
over a ``world`` (the simulator's, or a stationary one).
"""
