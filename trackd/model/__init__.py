"""The data model: the records a run is made of (:mod:`trackd.model.records`) and the motion
primitives its ticks choose from (:mod:`trackd.model.actions`)."""
