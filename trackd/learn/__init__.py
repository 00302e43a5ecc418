"""Learning from demonstration, offline: logged runs → dataset → edit → train → export.

- :mod:`trackd.learn.dataset` — windows of m tick observations labelled with the teleop action,
  by mode; train/validation split by run.
- :mod:`trackd.learn.edit` — cut spans / keep a span / merge runs, only at idle states.
- :mod:`trackd.learn.model` — the torch network (normalisation, 2-layer LSTM, fully connected).
  Default 64 hidden units (minutes on a 2-core CPU); the paper's 800 with ``--paper-size``.
- :mod:`trackd.learn.train` — class-weighted CE, Adam, seeded, resumable, early stopping, DDP.
- :mod:`trackd.learn.transfer` — restore the LSTM layers, re-initialise the head; steps vs scratch.
- :mod:`trackd.learn.export` — writes the policy file the daemon loads.
- :mod:`trackd.learn.report` — reports and training curves (a run's figure is :mod:`trackd.log.plot`).
- :mod:`trackd.learn.distributed` — the ``torchrun`` entry point.

The daemon imports nothing from here: its numpy inference (the policy file, the sliding window,
BLAS threads) is :mod:`trackd.inference`. Most of this package imports torch.
"""
