"""Policy inference as the daemon runs it: numpy only, no torch (the robot's install has none).

- :mod:`trackd.inference.sliding` — exact per-tick LSTM inference over a sliding window, used by
  the ``lstm`` policy; the torch network it mirrors is :mod:`trackd.learn.model`.
- :mod:`trackd.inference.policyfile` — the policy file: its checks, hash and schema (written by
  :mod:`trackd.learn.export`).
- :mod:`trackd.inference.threads` — bounding BLAS threads where inference runs.
"""
