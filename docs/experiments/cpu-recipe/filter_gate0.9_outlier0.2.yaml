# Chosen on the tuning sequences 0-39 for the cpu recipe's critic-sampled proposal (archive: kidnap-cpu).
injection_min_top_share: 0.9
outlier_weight: 0.2
