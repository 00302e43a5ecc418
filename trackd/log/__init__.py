"""The frame log: crash-safe, framed msgpack records of a run (docs/log-format.md).

- :mod:`trackd.log.format` — bytes: preamble, frames (marker, CRC-32/ISO-HDLC, length), encoding
- :mod:`trackd.log.header` — ``make_header(config, **extra)``
- :mod:`trackd.log.writer` — ``LogWriter(path, header)``: synchronous, for offline tools
- :mod:`trackd.log.reader` — ``LogReader(path)``: typed records, skipped byte ranges
- :mod:`trackd.log.sink` — the ``msgpack`` frame sink: never blocks a tick, rotates, fsyncs
- :mod:`trackd.log.export`, :mod:`trackd.log.mcap_export` — column arrays (.npz); MCAP for
  Foxglove and PlotJuggler
- :mod:`trackd.log.plot`, :mod:`trackd.log.view` — the run figure; the run viewer's HTML page
  (:mod:`trackd.log.view_page`), with a simulated run's path from :mod:`trackd.log.replay`
"""
