"""Learning from demonstration, offline: logged runs → dataset → edit → train → export.

- :mod:`trackd.learn.dataset` — windows of m tick observations labelled with the teleop action,
  by mode; train/validation split by run.
- :mod:`trackd.learn.edit` — cut spans / keep a span / merge runs, only at idle states.
- :mod:`trackd.learn.model` — the torch network (normalisation, 2-layer LSTM, fully connected).
  Default 64 hidden units (minutes on a 2-core CPU); the paper's 800 with ``--paper-size``.
- :mod:`trackd.learn.train` — class-weighted CE, Adam, seeded, resumable, early stopping, DDP.
- :mod:`trackd.learn.transfer` — restore the LSTM layers, re-initialise the head; steps vs scratch.
- :mod:`trackd.learn.export`, :mod:`trackd.learn.policyfile` — the policy file the daemon loads.
- :mod:`trackd.learn.sliding` — exact per-tick numpy inference (no torch) used by the ``lstm`` policy.
- :mod:`trackd.learn.report`, :mod:`trackd.learn.plot_run` — reports, curves, run plots.
- :mod:`trackd.learn.distributed` — the ``torchrun`` entry point.

Only ``sliding``, ``policyfile`` and ``threads`` are imported by the daemon; the rest imports torch.
"""
