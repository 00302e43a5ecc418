"""The MCU side of the serial link: a simulated MCU that speaks docs/protocol.md on a pseudo-terminal."""
