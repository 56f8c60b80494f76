mode_weight_power: 1.0
outlier_weight: 0.15
injection_min_top_share: 0.0  # no ambiguity gate (added in commit 4f3184d, default since commit ca50220)
