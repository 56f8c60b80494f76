injection_min_top_share: 0.0  # the ambiguity gate off: Augmented MCL injects from every frame (the default before commit ca50220)
