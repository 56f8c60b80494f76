mode_weight_power: 1.0
outlier_weight: 0.15
