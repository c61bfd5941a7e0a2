"""The algorithm: the config and its presets, the ensemble learner, acting and its statistics."""
