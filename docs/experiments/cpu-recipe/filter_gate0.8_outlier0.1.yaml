# The filter defaults before the cpu recipe's proposal (chosen for the v4 model; archive: kidnap-gate,
# kidnap-modebal). Pass it with --filter-config to re-run the earlier kidnap commands at today's code.
injection_min_top_share: 0.8
outlier_weight: 0.1
