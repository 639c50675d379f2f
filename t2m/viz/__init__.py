"""Optional viewers of a run (``t2m[viz]``): :mod:`t2m.viz.rerun` logs ``t2m run`` live to Rerun."""
