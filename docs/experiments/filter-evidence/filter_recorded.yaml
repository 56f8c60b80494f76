# For recorded bags with good odometry and a biased model (the shared kitchen's best, filter-evidence): a tempered
# measurement (the odometry dominates), and re-injection only where the proposal has named one place, moving with
# the odometry, on 3 consecutive frames more than 0.5 m from the belief. Costs the ceiling x2.7 in ATE.
likelihood_power: 0.1
outlier_weight: 0.5
injection_evidence_frames: 3
lost_likelihood: 1.0
evidence_injection: 0.5
belief_gate_m: 0.5
